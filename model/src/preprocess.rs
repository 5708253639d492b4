//! Image preprocessing as π0 expects it: resize with padding to the model's square input
//! (bilinear, aspect kept, black bars), then uint8 → `x / 255 · 2 − 1`.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use image::{RgbImage, imageops::FilterType};

use crate::error::ModelError;

/// Resizes `img` to fit in `side × side` keeping its aspect ratio, centred on black.
pub fn resize_with_pad(img: &RgbImage, side: u32) -> RgbImage {
    let (w, h) = img.dimensions();
    if (w, h) == (side, side) {
        return img.clone();
    }
    let ratio = (w as f64 / side as f64).max(h as f64 / side as f64);
    let nw = ((w as f64 / ratio) as u32).clamp(1, side);
    let nh = ((h as f64 / ratio) as u32).clamp(1, side);
    let resized = image::imageops::resize(img, nw, nh, FilterType::Triangle);
    let mut out = RgbImage::new(side, side);
    image::imageops::replace(
        &mut out,
        &resized,
        ((side - nw) / 2) as i64,
        ((side - nh) / 2) as i64,
    );
    out
}

/// An RGB image as a `[3, side, side]` tensor in `[-1, 1]`.
pub fn image_to_tensor(img: &RgbImage, side: u32, device: &Device) -> Tensor<3> {
    let img = resize_with_pad(img, side);
    let s = side as usize;
    let mut chw = vec![0f32; 3 * s * s];
    for (x, y, p) in img.enumerate_pixels() {
        for c in 0..3 {
            chw[c * s * s + y as usize * s + x as usize] = p[c] as f32 / 255.0 * 2.0 - 1.0;
        }
    }
    Tensor::from_data(TensorData::new(chw, [3, s, s]), device)
}

/// Reads a PNG/JPEG file, with an error naming it when it cannot be decoded.
pub fn read_image(path: &Path) -> Result<RgbImage, ModelError> {
    let img =
        image::open(path).map_err(|e| ModelError::Input(format!("{}: {e}", path.display())))?;
    Ok(img.to_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pads_wide_images_and_maps_to_unit_range() {
        let img = RgbImage::from_pixel(8, 4, image::Rgb([255, 255, 255]));
        let out = resize_with_pad(&img, 8);
        assert_eq!(out.get_pixel(0, 0).0, [0, 0, 0]); // top bar
        assert_eq!(out.get_pixel(4, 4).0, [255, 255, 255]);
        let t: Vec<f32> = image_to_tensor(&img, 8, &Device::flex())
            .into_data()
            .try_into_vec()
            .unwrap();
        assert_eq!(t[0], -1.0);
        assert_eq!(t[4 * 8 + 4], 1.0);
    }
}
