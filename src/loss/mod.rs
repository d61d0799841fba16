//! The TC-Depth objective: photometric + SSIM, auto-mask, smoothness, cycle mask, geometric,
//! motion and reference losses.
