//! Writes one sample of every report figure into a folder, from a small synthetic drive and
//! made-up numbers, to look at the plotting module's output:
//!
//! ```text
//! cargo run --release --example plot_gallery -- /tmp/plots
//! ```
//!
//! The "models" here are ground truth disturbed on purpose (one with a per-frame scale jitter,
//! one steady): the figures show layout and readability, not results.

use std::path::PathBuf;

use tcdepth::data::synth::world::World;
use tcdepth::data::synth::{SynthOptions, camera_poses, render_view, synth_intrinsics};
use tcdepth::export::gif::{grid_frames, write_gif};
use tcdepth::export::plot::{BarPlot, FlickerPlot, ImageGrid, LinePlot, SliceAt};
use tcdepth::export::{colorize, magma};
use tcdepth::tensor::Tensor;
use tcdepth::tensor::rng::Rng;
use tcdepth::train::log::{LossLog, plot_losses};

fn main() -> tcdepth::error::Result<()> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "plot_gallery".into()),
    );
    std::fs::create_dir_all(&out).map_err(|e| tcdepth::error::Error::io(&out, e))?;
    let mut rng = Rng::new(7);

    // Loss curves as the trainer logs them.
    let csv = out.join("log.csv");
    let mut log = LossLog::open(&csv, None)?;
    for step in 0..1500u64 {
        let t = step as f64;
        let mut terms = Vec::new();
        let mut total = 0.0;
        for s in 0..4 {
            let decay = (-t / (300.0 + 80.0 * s as f64)).exp();
            let noise = 1.0 + 0.15 * rng.normal();
            let ph = (0.06 + 0.12 * decay) * (1.0 + 0.05 * s as f64) * noise;
            let geo = (0.01 + 0.05 * decay) * noise;
            let sm = 1e-3 * (0.4 + decay) / (s + 1) as f64;
            let l = ph + 0.5 * geo + 1e-3 * sm;
            total += l / 4.0;
            terms.push((format!("photometric/s{s}"), ph as f32));
            terms.push((format!("geometric/s{s}"), geo as f32));
            terms.push((format!("smoothness/s{s}"), sm as f32));
            terms.push((format!("loss/s{s}"), l as f32));
        }
        terms.push(("reference".into(), 0.0));
        terms.push(("loss".into(), total as f32));
        log.append(step, 0, 1e-4, 10.0, &terms)?;
    }
    log.flush()?;
    plot_losses(&csv, &out.join("loss.png"))?;

    // A per-frame line plot, linear axis, several series.
    let xs: Vec<f64> = (0..40).map(|i| i as f64).collect();
    let md2: Vec<f64> = xs
        .iter()
        .map(|x| 0.9 + 0.2 * (x * 1.7).sin() + 0.05 * (x * 5.1).cos())
        .collect();
    let tc: Vec<f64> = xs.iter().map(|x| 0.6 + 0.08 * (x * 0.9).sin()).collect();
    let mut gap = tc.clone();
    gap[12] = f64::NAN;
    LinePlot::new("TCM per frame along drive 3 (sample data)")
        .x_label("frame")
        .y_label("TCM (m)")
        .series("Monodepth2", &xs, &md2)
        .series("TC-Depth", &xs, &gap)
        .save(&out.join("tcm_per_frame.png"))?;

    // Bars with error bars and a reference line.
    BarPlot::new("Temporal consistency over 3 seeds (sample data)")
        .y_label("TCM (m), lower is better")
        .group(
            "k = 3",
            &[
                ("Monodepth2", 0.880, 0.041),
                ("TC-Depth", 0.612, 0.052),
                ("untrained", 1.079, 0.01),
            ],
        )
        .group(
            "k = 5",
            &[
                ("Monodepth2", 0.912, 0.038),
                ("TC-Depth", 0.655, 0.047),
                ("untrained", 1.09, 0.012),
            ],
        )
        .group(
            "k = 7",
            &[
                ("Monodepth2", 0.951, 0.035),
                ("TC-Depth", 0.701, f64::NAN),
                ("untrained", 1.1, 0.02),
            ],
        )
        .reference_line("constant depth", 1.003)
        .save(&out.join("tcm_bars.png"))?;

    // A small drive: RGB, ground truth and two disturbed "models".
    let opts = SynthOptions {
        width: 320,
        height: 96,
        frames: 24,
        moving_cars: 2,
        ..SynthOptions::default()
    };
    let k = synth_intrinsics(opts.width, opts.height);
    let mut wrng = Rng::new(3);
    let world = World::build(
        wrng.next_u64(),
        5.0 + opts.frames as f64 + 90.0,
        opts.moving_cars,
        opts.speed,
    );
    let poses = camera_poses(&world, &opts, &mut wrng);
    let (mut rgb, mut gt, mut jitter, mut steady) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (i, p) in poses.iter().enumerate() {
        let v = render_view(
            &world,
            p,
            &k,
            opts.width,
            opts.height,
            &world.moving_shapes(i),
            1.0,
            1,
        );
        let disp: Vec<f32> = v
            .depth
            .data()
            .iter()
            .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
            .collect();
        let scale = 1.0 + 0.12 * rng.normal() as f32;
        jitter.push(Tensor::from_vec(
            &[opts.height, opts.width],
            disp.iter().map(|d| d * scale).collect(),
        ));
        steady.push(Tensor::from_vec(
            &[opts.height, opts.width],
            disp.iter().map(|d| d * 0.97 + 0.004).collect(),
        ));
        gt.push(Tensor::from_vec(&[opts.height, opts.width], disp));
        rgb.push(v.image.to_rgb_image());
    }
    let hi = 0.25;
    let mut grid = ImageGrid::new()
        .title("Disparity on held-out frames (sample data)")
        .column_titles(&["RGB", "ground truth", "Monodepth2", "TC-Depth"])
        .colorbar(magma, 0.0, hi, "disparity (1/m)");
    for f in [0usize, 8, 16] {
        grid = grid.labeled_row(
            &format!("frame {f}"),
            &[
                rgb[f].clone(),
                colorize(&gt[f], magma, 0.0, hi)?,
                colorize(&jitter[f], magma, 0.0, hi)?,
                colorize(&steady[f], magma, 0.0, hi)?,
            ],
        );
    }
    grid.save(&out.join("depth_grid.png"))?;

    FlickerPlot::new("Flicker over time (sample data)", SliceAt::Column(200))
        .context(&rgb[0])
        .model("ground truth", &gt)
        .model("Monodepth2", &jitter)
        .model("TC-Depth", &steady)
        .colorbar(magma, 0.0, hi, "disparity (1/m)")
        .save(&out.join("flicker.png"))?;

    let cells: Vec<Vec<_>> = (0..rgb.len())
        .map(|f| {
            Ok(vec![
                rgb[f].clone(),
                colorize(&gt[f], magma, 0.0, hi)?,
                colorize(&jitter[f], magma, 0.0, hi)?,
                colorize(&steady[f], magma, 0.0, hi)?,
            ])
        })
        .collect::<tcdepth::error::Result<_>>()?;
    let pictures = grid_frames(
        "The drive, frame by frame (sample data)",
        &["RGB", "ground truth", "Monodepth2", "TC-Depth"],
        (magma, 0.0, hi, "disparity (1/m)"),
        &cells,
    )?;
    write_gif(&out.join("drive.gif"), &pictures, 12)?;
    println!("wrote {}", out.display());
    Ok(())
}
