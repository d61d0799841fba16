//! The teacher-based motion mask and the motion-consistency loss (spec §5.6, §9.2).

use crate::autograd::Var;
use crate::tensor::Tensor;

/// Relative depth difference above which a pixel counts as moving.
pub const MOTION_THRESHOLD: f32 = 0.6;

/// `compute_motion_masks(teacher, student)`: 1 (static) where `(s − t)/t < 0.6` and
/// `(t − s)/s < 0.6`, else 0 — the paper's max(…) < 0.6. Evaluated in f32 as written (a NaN
/// gives 0). No gradient. `student` is the student's (upsampled) depth at the current scale,
/// `teacher` the teacher's scale-0 depth, both (B,1,H,W).
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn motion_mask(student_depth: &Tensor, teacher_depth: &Tensor) -> Tensor {
    assert_eq!(
        student_depth.shape(),
        teacher_depth.shape(),
        "motion_mask: student {:?} and teacher {:?} differ",
        student_depth.shape(),
        teacher_depth.shape()
    );
    let data = student_depth
        .data()
        .iter()
        .zip(teacher_depth.data())
        .map(|(&s, &t)| {
            let keep = (s - t) / t < MOTION_THRESHOLD && (t - s) / s < MOTION_THRESHOLD;
            if keep { 1.0 } else { 0.0 }
        })
        .collect();
    Tensor::from_vec(student_depth.shape(), data)
}

/// L_m of one scale: `mean(|1/D_student − 1/D_teacher| · (1 − M_m))` over all B·H·W pixels
/// (inverse-depth space and a plain mean, as the code does; the teacher is a constant).
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn motion_consistency_loss<'t>(
    student_depth: Var<'t>,
    teacher_depth: &Tensor,
    motion_mask: &Tensor,
) -> Var<'t> {
    let tape = student_depth.tape();
    assert_eq!(
        student_depth.shape(),
        teacher_depth.shape(),
        "motion_consistency_loss: student {:?} and teacher {:?} differ",
        student_depth.shape(),
        teacher_depth.shape()
    );
    let inv_t = tape.constant(teacher_depth.map(|t| 1.0 / t));
    let inv_s = tape.constant(Tensor::scalar(1.0)) / student_depth;
    let moving = motion_mask.map(|m| 1.0 - m);
    (inv_s - inv_t).abs().mask_mul(&moving).mean()
}
