//! A task's MuJoCo model: scene.xml compiled, the exporter's post-compile patches applied, and
//! the model fields that rendering and success checks read.

use mujoco_rs::mujoco_c::mjModel;
use mujoco_rs::prelude::*;

use crate::error::SimError;
use crate::export::{Patch, TaskExport};

/// Compiles the task's scene and applies its patches.
pub fn build_model(task: &TaskExport) -> Result<MjModel, SimError> {
    let name = task_label(task);
    let mut model = MjModel::from_xml_string(&task.xml).map_err(|e| SimError::Mujoco {
        task: name.clone(),
        message: format!("{e}"),
    })?;
    let ffi = model.ffi();
    let (nq, nv, nu) = (ffi.nq as usize, ffi.nv as usize, ffi.nu as usize);
    let s = &task.spec;
    if (nq, nv, nu) != (s.nq, s.nv, s.nu) {
        return Err(SimError::export(
            task.dir.join("task.json"),
            format!(
                "scene compiles to nq/nv/nu {nq}/{nv}/{nu}, task.json says {}/{}/{}",
                s.nq, s.nv, s.nu
            ),
        ));
    }
    if (ffi.opt.timestep - s.timestep).abs() > 0.0 {
        return Err(SimError::export(
            task.dir.join("task.json"),
            format!(
                "timestep {} in the scene, {} in task.json",
                ffi.opt.timestep, s.timestep
            ),
        ));
    }
    apply_patches(&mut model, &s.patches)
        .map_err(|m| SimError::export(task.dir.join("task.json"), m))?;
    let ffi = model.ffi();
    s.goal
        .check_indices(
            ffi.nbody as usize,
            ffi.nsite as usize,
            ffi.ngeom as usize,
            nq,
        )
        .map_err(|m| SimError::export(task.dir.join("task.json"), format!("goal: {m}")))?;
    Ok(model)
}

/// Writes patch rows into the model (sizes and values checked).
pub fn apply_patches(model: &mut MjModel, patches: &[Patch]) -> Result<(), String> {
    for p in patches {
        // SAFETY: `apply_patch` checks each row against the array's size.
        unsafe { apply_patch(model.ffi_mut(), p) }?;
    }
    Ok(())
}

/// Raises the offscreen framebuffer so cameras of `side` pixels fit.
pub fn ensure_offscreen_size(model: &mut MjModel, side: u32) {
    // SAFETY: plain integer fields of the visual struct.
    let vis = unsafe { &mut model.ffi_mut().vis.global };
    vis.offwidth = vis.offwidth.max(side as i32);
    vis.offheight = vis.offheight.max(side as i32);
}

/// "suite/NN name" for messages.
pub fn task_label(task: &TaskExport) -> String {
    format!(
        "{}/{} {}",
        task.spec.suite, task.spec.task_index, task.spec.task_name
    )
}

/// Writes one patch row into the raw model.
///
/// # Safety
/// `m` must be a valid, fully allocated mjModel.
unsafe fn apply_patch(m: &mut mjModel, p: &Patch) -> Result<(), String> {
    let (rows, width, f64_ptr, f32_ptr): (usize, usize, *mut f64, *mut f32) = match p.field.as_str()
    {
        "body_pos" => (m.nbody as usize, 3, m.body_pos, std::ptr::null_mut()),
        "body_quat" => (m.nbody as usize, 4, m.body_quat, std::ptr::null_mut()),
        "body_ipos" => (m.nbody as usize, 3, m.body_ipos, std::ptr::null_mut()),
        "body_iquat" => (m.nbody as usize, 4, m.body_iquat, std::ptr::null_mut()),
        "body_mass" => (m.nbody as usize, 1, m.body_mass, std::ptr::null_mut()),
        "geom_pos" => (m.ngeom as usize, 3, m.geom_pos, std::ptr::null_mut()),
        "geom_quat" => (m.ngeom as usize, 4, m.geom_quat, std::ptr::null_mut()),
        "geom_size" => (m.ngeom as usize, 3, m.geom_size, std::ptr::null_mut()),
        "geom_friction" => (m.ngeom as usize, 3, m.geom_friction, std::ptr::null_mut()),
        "site_pos" => (m.nsite as usize, 3, m.site_pos, std::ptr::null_mut()),
        "site_quat" => (m.nsite as usize, 4, m.site_quat, std::ptr::null_mut()),
        "site_size" => (m.nsite as usize, 3, m.site_size, std::ptr::null_mut()),
        "cam_pos" => (m.ncam as usize, 3, m.cam_pos, std::ptr::null_mut()),
        "cam_quat" => (m.ncam as usize, 4, m.cam_quat, std::ptr::null_mut()),
        "geom_rgba" => (m.ngeom as usize, 4, std::ptr::null_mut(), m.geom_rgba),
        "site_rgba" => (m.nsite as usize, 4, std::ptr::null_mut(), m.site_rgba),
        "mat_rgba" => (m.nmat as usize, 4, std::ptr::null_mut(), m.mat_rgba),
        other => return Err(format!("patch of unsupported field `{other}`")),
    };
    if p.index >= rows {
        return Err(format!(
            "patch {}[{}]: index out of range ({rows} rows)",
            p.field, p.index
        ));
    }
    if p.value.len() != width {
        return Err(format!(
            "patch {}[{}]: {} values, the field has {width}",
            p.field,
            p.index,
            p.value.len()
        ));
    }
    if p.value.iter().any(|v| !v.is_finite()) {
        return Err(format!("patch {}[{}]: non-finite value", p.field, p.index));
    }
    for (k, v) in p.value.iter().enumerate() {
        let at = p.index * width + k;
        // SAFETY: `at` < rows · width, the array's length.
        unsafe {
            if f64_ptr.is_null() {
                *f32_ptr.add(at) = *v as f32;
            } else {
                *f64_ptr.add(at) = *v;
            }
        }
    }
    Ok(())
}
