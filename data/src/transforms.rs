//! Image transforms for training: decode, resize with padding to the model's side, openpi's
//! augmentations (random 95 % crop resized back and a ±5° rotation on non-wrist cameras;
//! brightness 0.3 / contrast 0.4 / saturation 0.5 colour jitter on all), then `[-1, 1]` CHW.
//! Every random draw comes from the RNG passed in, so a batch is a pure function of its seed.

use image::RgbImage;
use image::imageops::FilterType;
use pi0_model::preprocess::resize_with_pad;
use rand::{Rng, RngExt};

/// Which augmentations to apply to one camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Augment {
    /// Random 95 % crop resized back, then a random rotation of up to ±5°.
    pub crop_rotate: bool,
    /// Colour jitter.
    pub color: bool,
}

fn crop_resize(img: &RgbImage, rng: &mut impl Rng) -> RgbImage {
    let (w, h) = img.dimensions();
    let (cw, ch) = (((w as f64) * 0.95) as u32, ((h as f64) * 0.95) as u32);
    let x = rng.random_range(0..=w - cw);
    let y = rng.random_range(0..=h - ch);
    let crop = image::imageops::crop_imm(img, x, y, cw, ch).to_image();
    image::imageops::resize(&crop, w, h, FilterType::Triangle)
}

fn rotate(img: &RgbImage, degrees: f64) -> RgbImage {
    let (w, h) = img.dimensions();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (s, c) = degrees.to_radians().sin_cos();
    let mut out = RgbImage::new(w, h);
    for (x, y, p) in out.enumerate_pixels_mut() {
        // Inverse-map each output pixel and sample bilinearly; outside is black.
        let (dx, dy) = (x as f64 - cx, y as f64 - cy);
        let sx = c * dx + s * dy + cx;
        let sy = -s * dx + c * dy + cy;
        if sx < 0.0 || sy < 0.0 || sx > (w - 1) as f64 || sy > (h - 1) as f64 {
            continue;
        }
        let (x0, y0) = (sx.floor() as u32, sy.floor() as u32);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
        for ch in 0..3 {
            let v = |xx, yy| img.get_pixel(xx, yy)[ch] as f64;
            let top = v(x0, y0) * (1.0 - fx) + v(x1, y0) * fx;
            let bottom = v(x0, y1) * (1.0 - fx) + v(x1, y1) * fx;
            p[ch] = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

fn color_jitter(chw: &mut [f32], pixels: usize, rng: &mut impl Rng) {
    let brightness = rng.random_range(0.7..1.3f32);
    let contrast = rng.random_range(0.6..1.4f32);
    let saturation = rng.random_range(0.5..1.5f32);
    let gray = |chw: &[f32], i: usize| {
        0.299 * chw[i] + 0.587 * chw[pixels + i] + 0.114 * chw[2 * pixels + i]
    };
    for v in chw.iter_mut() {
        *v = (*v * brightness).clamp(0.0, 1.0);
    }
    let mean_gray = (0..pixels).map(|i| gray(chw, i)).sum::<f32>() / pixels as f32;
    for v in chw.iter_mut() {
        *v = ((*v - mean_gray) * contrast + mean_gray).clamp(0.0, 1.0);
    }
    for i in 0..pixels {
        let g = gray(chw, i);
        for c in 0..3 {
            let v = &mut chw[c * pixels + i];
            *v = ((*v - g) * saturation + g).clamp(0.0, 1.0);
        }
    }
}

/// Decoded image → `[3, side, side]` values in `[-1, 1]`, augmented when `augment` is given.
pub fn prepare_image(
    img: &RgbImage,
    side: u32,
    augment: Option<Augment>,
    rng: &mut impl Rng,
) -> Vec<f32> {
    let mut img = resize_with_pad(img, side);
    if let Some(a) = augment
        && a.crop_rotate
    {
        img = crop_resize(&img, rng);
        let degrees = rng.random_range(-5.0..5.0);
        img = rotate(&img, degrees);
    }
    let s = side as usize;
    let pixels = s * s;
    let mut chw = vec![0f32; 3 * pixels];
    for (x, y, p) in img.enumerate_pixels() {
        for c in 0..3 {
            chw[c * pixels + y as usize * s + x as usize] = p[c] as f32 / 255.0;
        }
    }
    if augment.is_some_and(|a| a.color) {
        color_jitter(&mut chw, pixels, rng);
    }
    for v in chw.iter_mut() {
        *v = *v * 2.0 - 1.0;
    }
    chw
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn gradient() -> RgbImage {
        RgbImage::from_fn(32, 32, |x, y| {
            image::Rgb([(x * 8) as u8, (y * 8) as u8, 128])
        })
    }

    #[test]
    fn no_augmentation_is_the_plain_mapping() {
        let out = prepare_image(&gradient(), 32, None, &mut StdRng::seed_from_u64(0));
        assert_eq!(out[0], -1.0);
        assert!((out[31] - (248.0 / 255.0 * 2.0 - 1.0)).abs() < 1e-6);
    }

    #[test]
    fn augmentation_is_seeded_and_changes_the_image() {
        let a = Augment {
            crop_rotate: true,
            color: true,
        };
        let x = prepare_image(&gradient(), 32, Some(a), &mut StdRng::seed_from_u64(7));
        let y = prepare_image(&gradient(), 32, Some(a), &mut StdRng::seed_from_u64(7));
        let z = prepare_image(&gradient(), 32, Some(a), &mut StdRng::seed_from_u64(8));
        let plain = prepare_image(&gradient(), 32, None, &mut StdRng::seed_from_u64(7));
        assert_eq!(x, y);
        assert_ne!(x, z);
        assert_ne!(x, plain);
        assert!(x.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn zero_rotation_is_identity() {
        assert_eq!(rotate(&gradient(), 0.0), gradient());
    }
}
