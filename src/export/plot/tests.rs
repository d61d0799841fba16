use super::*;
use crate::export::magma;
use crate::tensor::Tensor;

fn is_ink(p: &image::Rgb<u8>) -> bool {
    p.0.iter().all(|&v| v < 120)
}

fn ink_in(img: &RgbImage, r: Rect) -> usize {
    let mut n = 0;
    for y in r.y.max(0)..r.bottom().min(img.height() as i64) {
        for x in r.x.max(0)..r.right().min(img.width() as i64) {
            if is_ink(img.get_pixel(x as u32, y as u32)) {
                n += 1;
            }
        }
    }
    n
}

fn check_linear(t: &[f64], lo: f64, hi: f64, max: usize) {
    assert!(t.len() >= 2 && t.len() <= max, "{t:?}");
    assert!(
        t[0] <= lo && *t.last().unwrap() >= hi,
        "{t:?} does not cover [{lo}, {hi}]"
    );
    let step = t[1] - t[0];
    let m = step / 10f64.powf(step.log10().floor());
    assert!(
        [1.0, 2.0, 5.0, 10.0].iter().any(|n| (m - n).abs() < 1e-6),
        "step {step} is not 1-2-5"
    );
    for w in t.windows(2) {
        assert!(
            ((w[1] - w[0]) - step).abs() < 1e-9 * step.abs().max(1.0),
            "{t:?}"
        );
    }
}

#[test]
fn linear_ticks_are_nice_and_cover_the_range() {
    assert_eq!(nice_ticks(0.0, 1.0, 6), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
    assert_eq!(
        nice_ticks(0.0, 999.0, 6),
        vec![0.0, 200.0, 400.0, 600.0, 800.0, 1000.0]
    );
    for &(lo, hi, n) in &[
        (0.013, 0.087, 5),
        (-3.0, 7.0, 6),
        (1e-7, 3e-7, 4),
        (12345.0, 98765.0, 8),
        (0.95, 1.05, 3),
        (-1.0, -0.2, 5),
    ] {
        check_linear(&nice_ticks(lo, hi, n), lo, hi, n);
    }
    let t = nice_ticks(5.0, 5.0, 5);
    check_linear(&t, 4.5, 5.5, 5);
    let t = nice_ticks(0.0, 0.0, 5);
    check_linear(&t, -1.0, 1.0, 5);
    assert!(nice_ticks(f64::NAN, 1.0, 5).is_empty());
    assert!(nice_ticks(0.0, f64::INFINITY, 5).is_empty());
}

#[test]
fn log_ticks_pick_decades_or_1_2_5() {
    let close = |a: &[f64], b: &[f64]| {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x / y - 1.0).abs() < 1e-9)
    };
    let t = log_ticks(0.081, 0.2, 6);
    assert!(close(&t, &[0.08, 0.09, 0.1, 0.2]), "{t:?}");
    let t = log_ticks(0.05, 0.9, 6);
    assert!(close(&t, &[0.05, 0.1, 0.2, 0.5, 1.0]), "{t:?}");
    let t = log_ticks(1e-4, 1.0, 6);
    assert!(close(&t, &[1e-4, 1e-3, 1e-2, 1e-1, 1.0]), "{t:?}");
    let t = log_ticks(2e-9, 500.0, 5);
    assert!(close(&t, &[1e-9, 1e-6, 1e-3, 1.0, 1e3]), "{t:?}");
    let t = log_ticks(3.0, 3.0, 6);
    assert!(t[0] <= 1.5 && *t.last().unwrap() >= 6.0, "{t:?}");
    assert!(log_ticks(0.0, 1.0, 5).is_empty());
    assert!(log_ticks(-1.0, 1.0, 5).is_empty());
    assert!(log_ticks(1.0, f64::NAN, 5).is_empty());
}

#[test]
fn tick_labels_have_just_enough_digits() {
    assert_eq!(format_tick(0.5, 0.5), "0.5");
    assert_eq!(format_tick(1.0, 0.5), "1.0");
    assert_eq!(format_tick(0.1 + 0.2, 0.1), "0.3");
    assert_eq!(format_tick(-0.0, 0.1), "0.0");
    assert_eq!(format_tick(0.25, 0.05), "0.25");
    assert_eq!(format_tick(200.0, 100.0), "200");
    assert_eq!(format_tick(3e-5, 1e-5), "3e-5");
    assert_eq!(format_tick(2e6, 1e6), "2e6");
    assert_eq!(format_tick(2e-5, f64::NAN), "2e-5");
    assert_eq!(format_tick(0.08, f64::NAN), "0.08");
    assert_eq!(format_tick(20.0, f64::NAN), "20");
    assert_eq!(value_label(0.95512), "0.955");
    assert_eq!(value_label(1.0), "1.00");
    assert_eq!(value_label(12.0), "12.0");
    assert_eq!(value_label(2e-5), "2e-5");
}

fn steps(n: usize) -> Vec<f64> {
    (0..n).map(|i| i as f64).collect()
}

#[test]
fn line_plot_size_and_text() {
    let xs = steps(50);
    let ys: Vec<f64> = xs.iter().map(|x| 0.3 * (-x / 20.0).exp() + 0.05).collect();
    let one = LinePlot::new("Loss")
        .x_label("step")
        .series("loss", &xs, &ys)
        .render()
        .unwrap();
    let top = title_height("Loss", "");
    assert_eq!((one.width(), one.height()), (650, (top + 426) as u32));
    // The title is drawn in its band, centred.
    let band = Rect {
        x: 250,
        y: 10,
        w: 150,
        h: top - 10,
    };
    assert!(ink_in(&one, band) > 50);
    let mut p = LinePlot::new("Loss").columns(2).panel_size(500, 300);
    for k in 0..5 {
        p = p.panel(&format!("term {k}")).series("a", &xs, &ys);
    }
    let five = p.render().unwrap();
    assert_eq!(
        (five.width(), five.height()),
        (1010, (top + 900 + 6) as u32)
    );
    // The y label is drawn, rotated, in the strip left of the tick labels: the inked rows of
    // that strip span the label's length.
    let span = |label: &str| {
        let img = LinePlot::new("Loss")
            .y_label(label)
            .series("loss", &xs, &ys)
            .render()
            .unwrap();
        let rows: Vec<i64> = (0..img.height() as i64)
            .filter(|&y| {
                ink_in(
                    &img,
                    Rect {
                        x: 15,
                        y,
                        w: TEXT_H,
                        h: 1,
                    },
                ) > 0
            })
            .collect();
        rows.last().unwrap() - rows.first().unwrap() + 1
    };
    for label in ["loss", "photometric loss (log scale)"] {
        assert_eq!(span(label), font::text_width(label, BODY), "{label}");
    }
}

#[test]
fn log_scale_is_stated_in_the_axis_label() {
    let xs = steps(20);
    let ys: Vec<f64> = xs.iter().map(|x| 1.0 / (x + 1.0)).collect();
    let top = title_height("L", "");
    let strip = |img: &RgbImage| {
        image::imageops::crop_imm(img, 10, top as u32, TEXT_H as u32 + 4, 380).to_image()
    };
    let log = LinePlot::new("L")
        .y_label("loss")
        .log_y(true)
        .series("a", &xs, &ys)
        .render()
        .unwrap();
    let stated = LinePlot::new("L")
        .y_label("loss (log scale)")
        .series("a", &xs, &ys)
        .render()
        .unwrap();
    let plain = LinePlot::new("L")
        .y_label("loss")
        .series("a", &xs, &ys)
        .render()
        .unwrap();
    assert_eq!(strip(&log), strip(&stated));
    assert_ne!(strip(&log), strip(&plain));
}

#[test]
fn line_plot_bad_and_missing_values() {
    let xs = steps(10);
    let e = LinePlot::new("T")
        .series("short", &xs, &xs[..9])
        .render()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`T`") && e.contains("short") && e.contains("10 x") && e.contains("9 y"),
        "{e}"
    );
    let e = LinePlot::new("T")
        .panel("empty")
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("no series"), "{e}");
    // NaN, infinities, non-positive values on a log axis and empty series are skipped.
    let mut ys: Vec<f64> = xs.iter().map(|x| x + 1.0).collect();
    ys[3] = f64::NAN;
    ys[5] = f64::INFINITY;
    ys[7] = -1.0;
    let img = LinePlot::new("T")
        .log_y(true)
        .smooth(3)
        .series("gaps", &xs, &ys)
        .series("empty", &[], &[])
        .panel("nothing positive")
        .series("zero", &xs, &[0.0; 10])
        .render()
        .unwrap();
    assert!(img.width() > 0);
    let all_nan = LinePlot::new("T")
        .series("nan", &xs, &[f64::NAN; 10])
        .render();
    assert!(all_nan.is_ok());
    let single = LinePlot::new("T").series("one", &[3.0], &[2.0]).render();
    assert!(single.is_ok());
}

#[test]
fn series_lines_are_drawn_in_their_colours() {
    let xs = steps(30);
    let img = LinePlot::new("")
        .series("flat", &xs, &[1.0; 30])
        .series("ramp", &xs, &xs)
        .render()
        .unwrap();
    let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    assert!(count(PALETTE[0]) > 200, "first series");
    assert!(count(PALETTE[1]) > 200, "second series");
}

#[test]
fn error_bars_span_mean_plus_minus_sd() {
    let p = BarPlot::new("TCM")
        .y_label("TCM (m)")
        .group("k = 3", &[("A", 0.8, 0.1), ("B", 0.5, 0.05)])
        .group("k = 5", &[("A", 0.9, f64::NAN), ("B", f64::NAN, 0.1)])
        .reference_line("constant depth", 1.0);
    let l = p.layout().unwrap();
    let py = |v: f64| {
        (l.area.bottom() as f64 - 1.0 - l.axis.frac(v) * (l.area.h - 1) as f64).round() as i64
    };
    assert_eq!(l.bars.len(), 4);
    assert_eq!(l.bars[0].err, Some((py(0.9), py(0.7))));
    assert_eq!(l.bars[1].err, Some((py(0.55), py(0.45))));
    assert_eq!(l.bars[2].err, None, "NaN sd: no error bar");
    assert!(l.bars[3].rect.is_none() && l.bars[3].label == "n/a");
    assert_eq!(l.bars[0].colour, l.bars[2].colour);
    assert_ne!(l.bars[0].colour, l.bars[1].colour);
    assert_eq!(l.bars[0].label, "0.800");
    // The axis reaches above the reference line, and each label sits above its error bar.
    assert!(l.axis.hi >= 1.0 && l.axis.lo == 0.0);
    assert!(l.bars[0].label_y < l.bars[0].err.unwrap().0);
    let r = l.bars[0].rect.unwrap();
    assert_eq!(r.y, py(0.8));
    assert_eq!(r.bottom(), py(0.0));
    let img = p.render().unwrap();
    let (t, b) = l.bars[0].err.unwrap();
    let cx = l.bars[0].centre as u32;
    assert!(is_ink(img.get_pixel(cx, t as u32)) && is_ink(img.get_pixel(cx, b as u32)));
    assert!(
        !is_ink(img.get_pixel(cx, (t - 4) as u32)),
        "error bar stops at mean + sd"
    );
    assert_eq!(
        img.get_pixel(cx, (b + 4) as u32).0,
        PALETTE[0],
        "bar below the error bar"
    );
    // The value label is drawn above the error bar.
    let lab = Rect {
        x: cx as i64 - 30,
        y: l.bars[0].label_y - 14,
        w: 60,
        h: 14,
    };
    assert!(ink_in(&img, lab) > 20);
}

#[test]
fn bar_plot_rejects_bad_input() {
    let e = BarPlot::new("X")
        .group("g", &[("A", 1.0, -0.1)])
        .render()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`X`") && e.contains("`A`") && e.contains("-0.1"),
        "{e}"
    );
    assert!(BarPlot::new("X").render().is_err());
    assert!(
        BarPlot::new("X")
            .group("g", &[("A", 1.0, 0.1)])
            .reference_line("r", f64::NAN)
            .render()
            .is_err()
    );
    // Negative means grow downwards from zero.
    let l = BarPlot::new("X")
        .group("g", &[("A", -2.0, 0.5), ("B", 1.0, 0.0)])
        .layout()
        .unwrap();
    assert!(l.axis.lo <= -2.5 && l.axis.hi >= 1.0);
    let r = l.bars[0].rect.unwrap();
    assert!(r.y < r.bottom() && l.bars[0].label_y > r.bottom());
}

fn test_image(w: u32, h: u32, c: [u8; 3]) -> RgbImage {
    RgbImage::from_pixel(w, h, image::Rgb(c))
}

#[test]
fn image_grid_layout_and_colour_bar() {
    let a = test_image(64, 32, [200, 0, 0]);
    let g = ImageGrid::new()
        .column_titles(&["rgb", "depth", "model"])
        .row(&[a.clone(), a.clone(), a.clone()])
        .labeled_row("frame 1", &[a.clone(), a.clone(), a.clone()]);
    let img = g.clone().render().unwrap();
    // Cells are 64×32 enlarged ×5: 320×160.
    let label_w = canvas::text_rect("frame 1", 0, 0, BODY, HAlign::Left, VAlign::Top).w;
    let left = 12 + label_w + 12;
    assert_eq!(img.width() as i64, left + 3 * 320 + 2 * 8 + 12);
    assert_eq!(
        img.height() as i64,
        title_height("", "") + TEXT_H + 8 + 2 * 160 + 8 + 12
    );
    let cb = g.colorbar(magma, 0.0, 80.0, "depth (m)").render().unwrap();
    assert!(cb.width() > img.width() + 40);
    // The bar runs from the top colour of the map to the bottom one.
    let x = (left + 3 * 320 + 2 * 8 + 20 + 5) as u32;
    let top = (title_height("", "") + TEXT_H + 8) as u32;
    assert_eq!(cb.get_pixel(x, top).0, magma(1.0));
    assert_eq!(cb.get_pixel(x, top + 2 * 160 + 8 - 1).0, magma(0.0));
    // Errors, not panics.
    assert!(ImageGrid::new().render().is_err());
    let e = ImageGrid::new()
        .row(std::slice::from_ref(&a))
        .row(&[a.clone(), a.clone()])
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("row 1 has 2 images"), "{e}");
    let e = ImageGrid::new()
        .column_titles(&["x", "y"])
        .row(std::slice::from_ref(&a))
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 column titles"), "{e}");
    assert!(
        ImageGrid::new()
            .row(std::slice::from_ref(&a))
            .colorbar(magma, 1.0, 1.0, "d")
            .render()
            .is_err()
    );
    assert!(
        ImageGrid::new()
            .row(&[test_image(0, 0, [0; 3])])
            .render()
            .is_err()
    );
}

fn frames(t: usize, h: usize, w: usize) -> Vec<Tensor> {
    (0..t)
        .map(|k| {
            Tensor::from_vec(
                &[1, h, w],
                (0..h * w)
                    .map(|i| (k * 100 + (i / w) * 10 + i % w) as f32)
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn flicker_slice_takes_one_line_per_frame() {
    let f = frames(4, 3, 5);
    let s = flicker_slice(&f, SliceAt::Column(2)).unwrap();
    assert_eq!(s.shape(), &[3, 4]);
    assert_eq!(s.data()[4 + 3], 312.0); // row 1, frame 3
    let r = flicker_slice(&f, SliceAt::Row(1)).unwrap();
    assert_eq!(r.shape(), &[5, 4]);
    assert_eq!(r.data()[4 * 4 + 2], 214.0); // column 4, frame 2
    assert!(flicker_slice(&f, SliceAt::Column(5)).is_err());
    assert!(flicker_slice(&f, SliceAt::Row(3)).is_err());
    assert!(flicker_slice(&[], SliceAt::Row(0)).is_err());
    let mut g = f.clone();
    g.push(Tensor::zeros(&[3, 4]));
    let e = flicker_slice(&g, SliceAt::Row(0)).unwrap_err().to_string();
    assert!(e.contains("frame 4"), "{e}");
}

#[test]
fn flicker_view_renders_models_side_by_side() {
    let f = frames(12, 16, 20);
    let one = FlickerPlot::new("F", SliceAt::Column(3))
        .model("A", &f)
        .render()
        .unwrap();
    let two = FlickerPlot::new("F", SliceAt::Column(3))
        .model("A", &f)
        .model("B", &f)
        .colorbar(magma, 0.0, 1200.0, "disparity")
        .context(&test_image(20, 16, [90, 90, 90]))
        .render()
        .unwrap();
    let four = FlickerPlot::new("F", SliceAt::Column(3))
        .model("A", &f)
        .model("B", &f)
        .model("C", &f)
        .model("D", &f)
        .render()
        .unwrap();
    assert!(
        four.width() > one.width() + 300,
        "{} vs {}",
        four.width(),
        one.width()
    );
    assert_eq!(one.height(), two.height());
    let e = FlickerPlot::new("F", SliceAt::Row(40))
        .model("A", &f)
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("`A`"), "{e}");
    assert!(FlickerPlot::new("F", SliceAt::Row(0)).render().is_err());
    let nan = vec![Tensor::full(&[4, 4], f32::NAN); 3];
    assert!(
        FlickerPlot::new("F", SliceAt::Row(0))
            .model("A", &nan)
            .render()
            .is_err()
    );
}
