//! Layers, parameter naming, safetensors I/O and model shapes (spec Appendix A, Appendix B).

use crate::scratch;

use tcdepth::autograd::Tape;
use tcdepth::model::decoders::RefDepthDecoder;
use tcdepth::model::{
    DrnArch, DrnEncoder, ModelConfig, PoseNet, TcDepth, Teacher, Training, check_student_size,
};
use tcdepth::nn::weights::{load, load_component, save, save_component};
use tcdepth::nn::{BnMode, Builder, Ctx, ParamStore};
use tcdepth::{Error, Tensor};

fn tmp(name: &str) -> std::path::PathBuf {
    static DIR: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| scratch::per_process("nn")).join(name)
}

fn small() -> ModelConfig {
    ModelConfig {
        width: 1.0 / 16.0,
        seed: 7,
    }
}

#[test]
fn reference_names_are_registered() {
    let mut store = ParamStore::new();
    let _m = TcDepth::new(&mut store, &ModelConfig::default());
    for n in [
        "encoder/encoder.conv1.weight",
        "encoder/encoder.bn1.running_var",
        "encoder/encoder.layer2.0.downsample.0.weight",
        "encoder/encoder.layer2.0.downsample.1.bias",
        "encoder/encoder.layer5.1.conv2.weight",
        "encoder/encoder.layer8.0.bn2.weight",
        "ref_depth/ref_disp",
        "ref_depth/conv.conv.conv.weight",
        "ref_depth/ddv.conv.bias",
        "spa_temp/module.0.spatial_attn.value_conv.weight",
        "spa_temp/module.2.spatial_attn.gamma",
        "spa_temp/module.1.spatial_attn.sigma_3d",
        "spa_temp/module.0.spatial_attn.context_conv.1.running_mean",
        "spa_temp/module.0.spatial_attn.ca_conv.0.weight",
        "spa_temp/module.0.spatial_attn.conv1.1.weight",
        "spa_temp/module.1.temp_attn.f_key.0.weight",
        "spa_temp/module.1.temp_attn.f_key.1.running_var",
        "spa_temp/module.1.temp_attn.f_value.weight",
        "spa_temp/module.1.temp_attn.f_out.bias",
        "spa_temp/module.1.temp_attn.fuse_layer.weight",
        "depth/decoder.0.conv.conv.weight",
        "depth/decoder.7.conv.conv.bias",
        "depth/decoder.8.conv.weight",
        "depth/decoder.11.conv.bias",
    ] {
        assert!(store.find(n).is_some(), "missing {n}");
    }
    let shape = |n: &str| store.get(store.find(n).unwrap()).shape().to_vec();
    assert_eq!(shape("encoder/encoder.conv1.weight"), [16, 3, 7, 7]);
    assert_eq!(
        shape("encoder/encoder.layer6.0.conv1.weight"),
        [512, 256, 3, 3]
    );
    assert_eq!(
        shape("spa_temp/module.0.temp_attn.f_key.0.weight"),
        [64, 512, 1, 1]
    );
    assert_eq!(
        shape("spa_temp/module.0.spatial_attn.conv1.0.weight"),
        [512, 1024, 1, 1]
    );
    assert_eq!(shape("depth/decoder.1.conv.conv.weight"), [128, 256, 3, 3]);
    assert_eq!(shape("depth/decoder.8.conv.weight"), [1, 128, 3, 3]);
    assert_eq!(shape("depth/decoder.11.conv.weight"), [1, 16, 3, 3]);
    assert!(
        store
            .find("spa_temp/module.0.temp_attn.f_query.0.weight")
            .is_none()
    );
    assert!(!store.is_trainable(store.find("ref_depth/ref_disp").unwrap()));
    assert!(
        !store.is_trainable(
            store
                .find("spa_temp/module.0.spatial_attn.sigma_3d")
                .unwrap()
        )
    );

    let mut t = ParamStore::new();
    let _ = Teacher::new(&mut t, &ModelConfig::default(), Training::Frozen);
    assert_eq!(
        t.get(t.find("teacher_depth/decoder.0.conv.conv.weight").unwrap())
            .shape(),
        [256, 512, 3, 3]
    );
    assert_eq!(
        t.get(t.find("teacher_depth/decoder.7.conv.conv.weight").unwrap())
            .shape(),
        [32, 96, 3, 3]
    );
    assert_eq!(
        t.get(t.find("teacher_depth/decoder.13.conv.weight").unwrap())
            .shape(),
        [1, 128, 3, 3]
    );
    assert_eq!(t.num_trainable(), 0, "the teacher is frozen");
    let mut p = ParamStore::new();
    let _ = PoseNet::new(&mut p, &ModelConfig::default());
    assert_eq!(
        p.get(p.find("pose_encoder/encoder.conv1.weight").unwrap())
            .shape(),
        [64, 6, 7, 7]
    );
    assert_eq!(
        p.get(p.find("pose/net.3.weight").unwrap()).shape(),
        [12, 256, 1, 1]
    );
}

#[test]
fn safetensors_round_trip_is_bit_exact() {
    let mut store = ParamStore::new();
    let _m = TcDepth::new(&mut store, &small());
    let path = tmp("roundtrip.safetensors");
    save(&store, &path).unwrap();
    let mut other = ParamStore::new();
    let _m2 = TcDepth::new(
        &mut other,
        &ModelConfig {
            seed: 99,
            ..small()
        },
    );
    load(&mut other, &path).unwrap();
    for id in store.ids() {
        let (a, b) = (
            store.get(id),
            other.get(other.find(store.name(id)).unwrap()),
        );
        assert_eq!(a.shape(), b.shape());
        assert!(
            a.data()
                .iter()
                .zip(b.data())
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "{}",
            store.name(id)
        );
    }
    // Per component, under the checkpoint's own names.
    let cpath = tmp("encoder.safetensors");
    save_component(&store, "encoder/", &cpath).unwrap();
    let bytes = std::fs::read(&cpath).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert!(st.names().contains(&"encoder.conv1.weight"));
    load_component(&mut other, "encoder/", &cpath).unwrap();
}

#[test]
fn wrong_files_give_clear_errors() {
    let mut store = ParamStore::new();
    let _m = TcDepth::new(&mut store, &small());
    let path = tmp("enc.safetensors");
    save_component(&store, "encoder/", &path).unwrap();

    // Mis-shaped: a store with a different width.
    let mut wide = ParamStore::new();
    let _w = TcDepth::new(
        &mut wide,
        &ModelConfig {
            width: 1.0 / 8.0,
            seed: 0,
        },
    );
    let e = load_component(&mut wide, "encoder/", &path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("enc.safetensors") && e.contains("has shape [1] but the model expects [2]"),
        "{e}"
    );

    // Missing: the file lacks the depth decoder's tensors.
    let e = load_component(&mut store, "depth/", &path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("missing") && e.contains("decoder.0.conv.conv.weight"),
        "{e}"
    );

    // Unexpected: a DRN-D-54 store reading a DRN-C-26 file.
    let mut d = ParamStore::new();
    let _ = DrnEncoder::new(
        &mut Builder::new(&mut d, 0),
        "encoder/encoder",
        DrnArch::D54,
        1.0 / 16.0,
    );
    let e = load_component(&mut d, "encoder/", &path).unwrap_err();
    assert!(matches!(e, Error::Weights(_)), "{e}");

    // Not a safetensors file, and a missing file.
    let junk = tmp("junk.safetensors");
    std::fs::write(&junk, b"not a safetensors file").unwrap();
    let e = load(&mut store, &junk).unwrap_err().to_string();
    assert!(e.contains("junk.safetensors"), "{e}");
    let e = load(&mut store, tmp("absent.safetensors")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");

    // Unexpected tensor in an otherwise valid file; the store stays unchanged on error.
    let mut s2 = ParamStore::new();
    let a = s2.add("a", Tensor::full(&[2], 1.0), true);
    let p2 = tmp("extra.safetensors");
    let mut s3 = s2.clone();
    s3.add("b", Tensor::zeros(&[3]), true);
    *s3.get_mut(a) = Tensor::full(&[2], 5.0);
    save(&s3, &p2).unwrap();
    let e = load(&mut s2, &p2).unwrap_err().to_string();
    assert!(e.contains("unexpected") && e.contains("`b`"), "{e}");
    assert_eq!(s2.get(a).data(), &[1.0, 1.0]);
}

#[test]
fn drn_shapes_and_size_rules() {
    // Appendix B.1 at a small width: S1 H/2, S2 H/4, S3 and X H/8.
    let mut store = ParamStore::new();
    let enc = DrnEncoder::new(
        &mut Builder::new(&mut store, 1),
        "encoder/encoder",
        DrnArch::C26,
        1.0 / 16.0,
    );
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let x = tape.constant(Tensor::rand_uniform(&[1, 3, 32, 64], 0.0, 1.0, 3));
    let f = enc.forward(&ctx, x);
    assert_eq!(f.s1.shape(), [1, 2, 16, 32]);
    assert_eq!(f.s2.shape(), [1, 4, 8, 16]);
    assert_eq!(f.s3.shape(), [1, 8, 4, 8]);
    assert_eq!(f.x.shape(), [1, 32, 4, 8]);
    // DRN-D-54 topology.
    let mut store = ParamStore::new();
    let enc = DrnEncoder::new(
        &mut Builder::new(&mut store, 1),
        "encoder/encoder",
        DrnArch::D54,
        1.0 / 16.0,
    );
    assert_eq!(enc.out_channels(), [2, 16, 32, 32]);
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let f = enc.forward(
        &ctx,
        tape.constant(Tensor::rand_uniform(&[1, 3, 32, 64], 0.0, 1.0, 3)),
    );
    assert_eq!(f.s2.shape(), [1, 16, 8, 16]);
    assert_eq!(f.x.shape(), [1, 32, 4, 8]);

    assert!(check_student_size(64, 208).is_ok());
    assert!(matches!(check_student_size(60, 208), Err(Error::Config(_))));
    let mut store = ParamStore::new();
    let m = TcDepth::new(&mut store, &small());
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let bad = tape.constant(Tensor::zeros(&[1, 3, 3, 20, 32]));
    let e = m.forward(&ctx, bad).unwrap_err().to_string();
    assert!(e.contains("20×32"), "{e}");
}

#[test]
fn reference_decoder_zero_logits_give_mean_bin() {
    // Appendix B.3: all-zero logits → r = mean of the bins = 5.005.
    let mut store = ParamStore::new();
    let dec = RefDepthDecoder::new(
        &mut Builder::new(&mut store, 0),
        "ref_depth/",
        8,
        1.0 / 32.0,
    );
    for id in store.ids().collect::<Vec<_>>() {
        if store.name(id).starts_with("ref_depth/ddv") {
            let s = store.get(id).shape().to_vec();
            *store.get_mut(id) = Tensor::zeros(&s);
        }
    }
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let r = dec.forward(
        &ctx,
        tape.constant(Tensor::rand_uniform(&[2, 8, 3, 5], 0.0, 1.0, 1)),
    );
    assert!(r.value().data().iter().all(|&v| (v - 5.005).abs() < 1e-4));
}

#[test]
fn train_mode_updates_running_stats_outside_the_tape() {
    let mut store = ParamStore::new();
    let m = TcDepth::new(&mut store, &small());
    let before = store.clone();
    let upd = {
        let tape = Tape::new();
        let ctx = Ctx::new(&tape, &store, BnMode::Train);
        let x = tape.constant(Tensor::rand_uniform(&[1, 3, 3, 32, 64], 0.0, 1.0, 5));
        let o = m.forward(&ctx, x).unwrap();
        let l = o.depth.disp[0][0].mean();
        let g = tape.backward(l);
        assert!(
            g.param(store.find("encoder/encoder.conv1.weight").unwrap())
                .is_some()
        );
        ctx.into_updates()
    };
    // DRN BNs + 3 blocks × (3 spatial BNs + 9 temporal key/query calls).
    let n_drn = store
        .ids()
        .filter(|&id| {
            store.name(id).starts_with("encoder/") && store.name(id).ends_with("running_mean")
        })
        .count();
    assert_eq!(upd.len(), n_drn + 3 * (3 + 9));
    upd.apply(&mut store);
    let rm = store.find("encoder/encoder.bn1.running_mean").unwrap();
    assert_ne!(store.get(rm), before.get(rm));
    let w = store.find("encoder/encoder.conv1.weight").unwrap();
    assert_eq!(store.get(w), before.get(w));
}
