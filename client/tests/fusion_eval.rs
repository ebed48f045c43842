//! `pinpoint eval fusion` on the real Aristarchus DEM and image (../shared/testdata), and its
//! errors on bad input. Skips, saying so, when the test data is absent.

#![allow(clippy::panic)]

use std::path::PathBuf;

use pinpoint_client::fusion_eval::{EvalError, Method, eval_fusion};
use pinpoint_core::terrain::fusion::PaperParams;

fn aristarchus() -> Option<(PathBuf, PathBuf)> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/testdata/lunar/aristarchus_imp");
    let (tif, png) = (dir.join("layers.tif"), dir.join("pic.png"));
    if tif.exists() && png.exists() {
        Some((tif, png))
    } else {
        eprintln!(
            "SKIPPED: {} is absent (the shared test data is laid beside the clone)",
            dir.display()
        );
        None
    }
}

fn rmse(v: &serde_json::Value) -> f64 {
    v["rmse_m"]
        .as_f64()
        .unwrap_or_else(|| panic!("no rmse_m in {v}"))
}

#[test]
fn the_exact_mrf_beats_the_paper_initialisation_and_matches_the_reference() {
    let Some((tif, png)) = aristarchus() else {
        return;
    };
    let params = PaperParams::default();
    let run = |method, iterations| {
        eval_fusion(&tif, 0, &png, 0.01, 0.0, 1, method, iterations, &params)
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let interp = run(Method::Interp, 0);
    let paper = run(Method::Paper, 200);
    let exact = run(Method::Exact, 0);
    assert_eq!(exact["rows"], 237);
    assert_eq!(exact["cols"], 256);
    assert_eq!(exact["readings"], 607);
    assert!(
        exact["relative_residual"].as_f64().unwrap_or(1.0) <= 1e-6,
        "{exact}"
    );
    // The exact solve of the paper's energy is at least as good as 200 sweeps of it, and both
    // beat the initialisation they start from.
    assert!(rmse(&exact) <= rmse(&paper) + 1e-9, "{exact}\n{paper}");
    assert!(rmse(&paper) < rmse(&interp), "{paper}\n{interp}");
    // A reference implementation of the paper's energy measured about 1.8 m here.
    assert!(
        (1.5..2.5).contains(&rmse(&exact)),
        "exact RMSE {} m",
        rmse(&exact)
    );
}

#[test]
fn bad_input_gets_a_clear_error() {
    let Some((tif, png)) = aristarchus() else {
        return;
    };
    let params = PaperParams::default();
    match eval_fusion(&tif, 0, &png, 0.01, 0.0, 1, Method::Exact, 0, &params)
        .and_then(|_| eval_fusion(&tif, 9, &png, 0.01, 0.0, 1, Method::Exact, 0, &params))
    {
        Err(EvalError::NoBand { band: 9, bands, .. }) => assert!(bands >= 1),
        other => panic!("band 9: {other:?}"),
    }
    let e = eval_fusion(&tif, 0, &png, 0.0, 0.0, 1, Method::Exact, 0, &params)
        .err()
        .unwrap_or_else(|| panic!("fraction 0 accepted"));
    assert!(e.to_string().contains("--fraction"), "{e}");
    let e = eval_fusion(&png, 0, &png, 0.01, 0.0, 1, Method::Exact, 0, &params)
        .err()
        .unwrap_or_else(|| panic!("a PNG accepted as a GeoTIFF"));
    assert!(e.to_string().contains("pic.png"), "{e}");
}
