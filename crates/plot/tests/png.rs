use kairos_plot::{HeatMap, PlotError, Series, heat_map, line_plot};

fn png_dims(path: &std::path::Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    let w = u32::from_be_bytes(b[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(b[20..24].try_into().unwrap());
    (w, h)
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("kairos-plot-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn line_plot_writes_png() {
    let x: Vec<f64> = (0..200).map(|i| i as f64 * 0.01).collect();
    let y1 = x.iter().map(|t| t.sin()).collect();
    let mut y2: Vec<f64> = x.iter().map(|t| t.cos()).collect();
    y2[10] = f64::NAN; // skipped, not an error
    let p = tmp("line.png");
    line_plot(
        &p,
        "sin & cos",
        "t [s]",
        "value",
        &[
            Series::new("sin", x.clone(), y1),
            Series::points("cos", x, y2),
        ],
    )
    .unwrap();
    assert_eq!(png_dims(&p), (kairos_plot::WIDTH, kairos_plot::HEIGHT));
}

#[test]
fn length_mismatch_names_series() {
    let e = line_plot(
        tmp("bad.png"),
        "t",
        "x",
        "y",
        &[Series::new("bad", vec![0.0, 1.0], vec![0.0])],
    )
    .unwrap_err();
    assert!(matches!(e, PlotError::Length { ref label, nx: 2, ny: 1 } if label == "bad"));
    let e = line_plot(tmp("empty.png"), "t", "x", "y", &[]).unwrap_err();
    assert!(matches!(e, PlotError::Empty));
}

#[test]
fn heat_map_writes_png_and_checks_shape() {
    let x = vec![0.1, 0.15, 0.2];
    let y = vec![0.3, 0.4];
    let p = tmp("heat.png");
    heat_map(
        &p,
        "success",
        "lift-off [s]",
        "touch-down [s]",
        &HeatMap {
            x: x.clone(),
            y: y.clone(),
            values: vec![0.0, 1.0, f64::NAN, 1.0, 0.0, 1.0],
            range: Some((0.0, 1.0)),
            annotate: true,
        },
    )
    .unwrap();
    assert_eq!(png_dims(&p), (kairos_plot::WIDTH, kairos_plot::HEIGHT));
    let e = heat_map(
        &p,
        "bad",
        "x",
        "y",
        &HeatMap {
            x,
            y,
            values: vec![0.0; 5],
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(
        e,
        PlotError::HeatMapShape {
            rows: 2,
            cols: 3,
            n: 5
        }
    ));
}
