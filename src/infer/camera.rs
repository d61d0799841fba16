//! The camera of a prediction: where its pixel intrinsics come from ([`CameraSource`]) and how
//! they compare with the camera the model was trained with ([`camera_check`] for a prediction,
//! [`sequence_camera_note`] for an evaluated sequence).

use nalgebra::Matrix3;

use crate::camera::Intrinsics;

/// Where the pixel intrinsics of a frame come from.
#[derive(Clone, Copy, Debug)]
pub enum CameraSource {
    /// In pixels of the native image.
    Pixels(Intrinsics),
    /// Normalised, scaled to each image's size.
    Normalised(Intrinsics),
}

impl CameraSource {
    /// The JSON record of the source (`predict.json` `intrinsics`).
    pub fn describe(&self) -> serde_json::Value {
        let (kind, k) = match self {
            CameraSource::Pixels(k) => ("pixels of the native image", k),
            CameraSource::Normalised(k) => ("normalised (× image width / height)", k),
        };
        serde_json::json!({ "kind": kind, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy })
    }

    /// The pixel intrinsics matrix of a `w × h` image.
    pub fn at(&self, w: usize, h: usize) -> Matrix3<f64> {
        let k = match self {
            CameraSource::Pixels(k) => *k,
            CameraSource::Normalised(n) => Intrinsics::from_normalised(n, w, h),
        };
        Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0)
    }
}

/// Compares the intrinsics in use (`source`, described as `origin`) with the camera the model was
/// trained with (`recorded`, normalised) at the frame size `w × h`: the JSON record of
/// `predict.json`, with a `note` when they differ by more than 0.5 % (a network trained on
/// another camera sees a different focal length, which changes its depth scale).
pub fn camera_check(
    source: &CameraSource,
    origin: &str,
    recorded: Option<Intrinsics>,
    w: usize,
    h: usize,
) -> serde_json::Value {
    let Some(rec) = recorded else {
        return serde_json::json!({ "recorded": false });
    };
    let used = Intrinsics::from_matrix(&source.at(w, h)).normalised(w, h);
    let agree = used.agrees_with(&rec, 5e-3);
    let px = Intrinsics::from_normalised(&rec, w, h);
    let mut v = serde_json::json!({
        "recorded": true,
        "normalised": { "fx": rec.fx, "fy": rec.fy, "cx": rec.cx, "cy": rec.cy },
        "agree": agree,
    });
    if !agree {
        v["note"] = serde_json::Value::String(format!(
            "the intrinsics from {origin} ({:.2}, {:.2}, {:.2}, {:.2} px at {w}×{h}) differ from \
             the camera the checkpoint was trained with ({:.2}, {:.2}, {:.2}, {:.2} px at this \
             size); the given ones are used",
            used.fx * w as f64,
            used.fy * h as f64,
            used.cx * w as f64,
            used.cy * h as f64,
            px.fx,
            px.fy,
            px.cx,
            px.cy
        ));
    }
    v
}

/// The note for a sequence `name` whose pixel intrinsics `k` at its image size `w × h` differ
/// from the camera the model was trained with (`recorded`, normalised) by more than 0.5 %; `None`
/// when they agree or nothing was recorded. The sequence's intrinsics are used for the ground
/// truth either way, but a network trained on another camera sees another focal length, which
/// changes its depth scale.
pub fn sequence_camera_note(
    name: &str,
    k: &Matrix3<f64>,
    recorded: Option<Intrinsics>,
    (w, h): (usize, usize),
) -> Option<String> {
    let rec = recorded?;
    let k = Intrinsics::from_matrix(k);
    if k.normalised(w, h).agrees_with(&rec, 5e-3) {
        return None;
    }
    let px = Intrinsics::from_normalised(&rec, w, h);
    Some(format!(
        "{name} has intrinsics ({:.2}, {:.2}, {:.2}, {:.2}) px at {w}×{h}, the checkpoint \
         was trained with ({:.2}, {:.2}, {:.2}, {:.2}) px at that size; the sequence's are \
         used for the ground truth",
        k.fx, k.fy, k.cx, k.cy, px.fx, px.fy, px.cx, px.cy
    ))
}
