//! Episode videos as animated GIFs (no external encoder needed).

use std::path::Path;

use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbImage};

use crate::error::SimError;

/// Writes `frames` as a looping GIF at `fps`, atomically (temp file + rename).
pub fn write_gif(path: &Path, frames: &[RgbImage], fps: u32) -> Result<(), SimError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| SimError::io(dir, e))?;
    }
    let tmp = path.with_extension("gif.tmp");
    let file = std::fs::File::create(&tmp).map_err(|e| SimError::io(&tmp, e))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(Repeat::Infinite)
        .map_err(|e| SimError::Render(format!("{}: {e}", path.display())))?;
    let delay = Delay::from_numer_denom_ms(1000, fps.max(1));
    for f in frames {
        let rgba = image::DynamicImage::ImageRgb8(f.clone()).to_rgba8();
        enc.encode_frame(Frame::from_parts(rgba, 0, 0, delay))
            .map_err(|e| SimError::Render(format!("{}: {e}", path.display())))?;
    }
    drop(enc);
    std::fs::rename(&tmp, path).map_err(|e| SimError::io(path, e))
}
