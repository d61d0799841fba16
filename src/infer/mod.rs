//! Inference: the networks of a run ([`Networks`], one variant per [`ModelKind`], built from a
//! [`NetworkSpec`]), their predictions without recording (disparities of triplets, of all three
//! views, of a data set; relative poses), the trained-model [`Predictor`] with the evaluation
//! loader's preprocessing, the triplets and frame window of a sequence, disparity → depth, and the
//! camera of a prediction. `tcdepth predict`, `eval`, `eval-pose`, `tcm`, `refine`, `demo`,
//! `reproduce` and the trainer's validation all predict through this module.
//!
//! **Floor**: above `model`, `nn`, `geometry`, `autograd` and `tensor`, beside `data`, `metrics`
//! and `progress`, all of which it may import; below `train` and `cli`, which import it. It never
//! sees the training options or the checkpoint format (both `train`'s): `train` turns its options
//! into a [`NetworkSpec`] and [`InferenceOptions`] and rebuilds a checkpoint's networks with
//! [`Networks::build`] and the recorded weights.
//!
//! | item | what |
//! |---|---|
//! | [`networks`] | [`ModelKind`], [`NetworkSpec`], [`Networks`], [`predict_disp`], [`predict_disp_triplets`], [`predict_disp_views`], [`EncodedFrame`], [`encode_frame`], [`predict_disp_views_encoded`], [`predict_pose`], [`predict_dataset`] |
//! | [`predictor`] | [`InferenceOptions`], [`Predictor`] (disparities of views and data sets, relative poses, depth), [`PostProcess`], [`Frame`], [`FrameWindow`], [`triplet_of`], [`joint_snippet`] |
//! | [`camera`] | [`CameraSource`] (pixel or normalised intrinsics), [`camera_check`] and [`sequence_camera_note`] against the trained camera |

pub mod camera;
pub mod networks;
pub mod predictor;

pub use camera::{CameraSource, camera_check, sequence_camera_note};
pub use networks::{
    EncodedFrame, ModelKind, NetworkSpec, Networks, encode_frame, predict_dataset, predict_disp,
    predict_disp_triplets, predict_disp_views, predict_disp_views_encoded, predict_pose, view,
};
pub use predictor::{
    Frame, FrameWindow, InferenceOptions, PostProcess, Predictor, joint_snippet, triplet_of,
};
