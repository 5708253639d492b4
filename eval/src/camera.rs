//! Offscreen cameras over EGL (Mesa llvmpipe on a CPU machine, the GPU's EGL device where there
//! is one). One renderer per environment, built on first use in the thread that owns it.

use image::RgbImage;
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::error::SimError;
use crate::export::RenderSpec;

/// Renders a model's fixed cameras at one square size.
pub struct Cameras {
    renderer: MjRenderer,
    side: u32,
}

impl Cameras {
    /// Builds the renderer (uploads meshes and textures: 1–3 s for a LIBERO scene on a CPU).
    /// Geom and site groups and flags as robosuite set them (collision geoms hidden).
    pub fn new(
        model: &MjModel,
        side: u32,
        first_camera: usize,
        spec: &RenderSpec,
    ) -> Result<Self, SimError> {
        let mut opt = MjvOption::default();
        opt.geomgroup = spec.vopt_geomgroup;
        opt.sitegroup = spec.vopt_sitegroup;
        for (f, v) in opt.flags.iter_mut().zip(&spec.vopt_flags) {
            *f = *v;
        }
        let renderer = MjRenderer::builder()
            .width(side)
            .height(side)
            .camera(MjvCamera::new_fixed(first_camera))
            .opts(opt)
            .rgb(true)
            .depth(false)
            .build(model)
            .map_err(|e| SimError::Render(format!("could not create an EGL renderer: {e}")))?;
        Ok(Cameras { renderer, side })
    }

    /// Image side in pixels.
    pub fn side(&self) -> u32 {
        self.side
    }

    /// Renders camera `id` from the data's current kinematics, upright (row 0 at the top).
    pub fn render(
        &mut self,
        data: &mut MjData<Box<MjModel>>,
        id: usize,
    ) -> Result<RgbImage, SimError> {
        self.renderer.set_camera(MjvCamera::new_fixed(id));
        self.renderer
            .sync_data(data)
            .map_err(|e| SimError::Render(format!("camera {id}: {e}")))?;
        self.renderer
            .render()
            .map_err(|e| SimError::Render(format!("camera {id}: {e}")))?;
        let rgb = self
            .renderer
            .rgb_flat()
            .ok_or_else(|| SimError::Render("no RGB buffer".into()))?;
        RgbImage::from_raw(self.side, self.side, rgb.to_vec())
            .ok_or_else(|| SimError::Render("RGB buffer of the wrong size".into()))
    }
}

/// robosuite's raw camera array (OpenGL rows, bottom first) from an upright image.
pub fn to_robosuite_raw(upright: &RgbImage) -> RgbImage {
    image::imageops::flip_vertical(upright)
}

/// The image as LIBERO-trained policies see it (openpi rotates robosuite's raw array by 180°):
/// the upright image mirrored left–right.
pub fn to_policy_view(upright: &RgbImage) -> RgbImage {
    image::imageops::flip_horizontal(upright)
}
