use super::*;

const W: f64 = 640.0;
const H: f64 = 480.0;

/// Zoom 1.04, rotation 0.05 rad, translation and a mild perspective row.
fn homography() -> Matrix3<f64> {
    let (s, c) = (0.05f64.sin() * 1.04, 0.05f64.cos() * 1.04);
    Matrix3::from_row_slice(&[c, -s, 12.5, s, c, -7.25, 2e-5, -3e-5, 1.0])
}

fn affine_parts() -> AffineParts {
    let (translation_px, scale) = ([-9.0, 4.5], [0.97, 1.02]);
    AffineParts {
        translation_px,
        rotation_rad: -0.08,
        scale,
        shear: 0.03,
    }
}

fn uniform(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn gauss(rng: &mut SplitMix64) -> f64 {
    let (u1, u2) = (uniform(rng, 0.0, 1.0), uniform(rng, 0.0, 1.0));
    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn map(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    project(h, p).unwrap_or([f64::NAN; 2])
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// `n` tracks under `h`, each an outlier with probability `outliers` (its `to` uniform in
/// the image, at least 5 px off); inliers get Gaussian noise of `sigma_px` on `to`.
fn scene(h: &Matrix3<f64>, n: usize, outliers: f64, sigma_px: f64) -> Vec<(Correspondence, bool)> {
    let mut rng = SplitMix64(n as u64);
    let mut out = Vec::new();
    for _ in 0..n {
        let from_px = [uniform(&mut rng, 0.0, W), uniform(&mut rng, 0.0, H)];
        let exact = map(h, from_px);
        let inlier = uniform(&mut rng, 0.0, 1.0) >= outliers;
        let mut to_px = exact.map(|v| v + sigma_px * gauss(&mut rng));
        while !inlier && dist(to_px, exact) <= 5.0 {
            to_px = [uniform(&mut rng, 0.0, W), uniform(&mut rng, 0.0, H)];
        }
        out.push((Correspondence { from_px, to_px }, inlier));
    }
    out
}

fn tracks(h: &Matrix3<f64>, n: usize) -> Vec<Correspondence> {
    scene(h, n, 0.0, 0.0).into_iter().map(|(c, _)| c).collect()
}

/// Largest and RMS distance between the fit's and the truth's image of a 33 x 25 grid, px.
fn grid_error(fit: &MotionFit, h: &Matrix3<f64>) -> (f64, f64) {
    let (mut worst, mut sum2): (f64, f64) = (0.0, 0.0);
    for (i, j) in (0..=32).flat_map(|i| (0..=24).map(move |j| (i, j))) {
        let p = [W * f64::from(i) / 32.0, H * f64::from(j) / 24.0];
        let d = dist(fit.apply(p).unwrap_or([f64::NAN; 2]), map(h, p));
        assert!(d.is_finite(), "no image of {p:?}");
        (worst, sum2) = (worst.max(d), sum2 + d * d);
    }
    (worst, (sum2 / (33.0 * 25.0)).sqrt())
}

fn params(model: MotionModel) -> RansacParams {
    RansacParams {
        seed: 7,
        ..RansacParams::new(model)
    }
}

fn fit(pts: &[Correspondence], model: MotionModel) -> MotionFit {
    fit_motion(pts, &params(model)).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn recovers_an_exact_homography() {
    let h = homography();
    let f = fit(&tracks(&h, 100), MotionModel::Homography);
    assert!(f.inlier_count == 100 && f.rms_error_px < 1e-9, "{f:?}");
    assert!(grid_error(&f, &h).0 < 1e-9);
    let rel = (f.matrix - h).abs().max() / h.abs().max();
    assert!(rel < 1e-9, "matrix off by {rel:e}:\n{}", f.matrix);
    assert_eq!(f.decompose_affine(), None);
}

#[test]
fn recovers_an_exact_affine_map_and_its_parts() {
    let h = affine_parts().to_matrix();
    let f = fit(&tracks(&h, 50), MotionModel::Affine);
    assert!(f.inlier_count == 50 && f.rms_error_px < 1e-9, "{f:?}");
    assert!(grid_error(&f, &h).0 < 1e-9);
    assert_eq!(f.matrix.row(2), Matrix3::identity().row(2));
    let (p, w) = (
        f.decompose_affine().unwrap_or_else(|| panic!("none")),
        affine_parts(),
    );
    let got = [
        p.translation_px[0],
        p.translation_px[1],
        p.rotation_rad,
        p.scale[0],
        p.scale[1],
    ];
    let want = [
        w.translation_px[0],
        w.translation_px[1],
        w.rotation_rad,
        w.scale[0],
        w.scale[1],
    ];
    for (g, w) in got
        .iter()
        .chain([&p.shear])
        .zip(want.iter().chain([&w.shear]))
    {
        assert!((g - w).abs() < 1e-9, "{p:?}");
    }
    let l = f
        .local_affine([100.0, 50.0])
        .unwrap_or_else(|| panic!("none"));
    assert!((l - f.matrix).abs().max() < 1e-12);
}

/// 1000 tracks, 30 % outliers, 0.3 px noise on each coordinate of the inliers' `to`: ~700
/// inliers fix a homography to ~0.04 px RMS over the image, ~0.1 px at the corners (over 20
/// seeds the worst grid RMS was 0.056 px and the worst point 0.21 px).
fn check_noisy(model: MotionModel, h: &Matrix3<f64>) {
    let (pts, truth): (Vec<_>, Vec<_>) = scene(h, 1000, 0.3, 0.3).into_iter().unzip();
    let f = fit(&pts, model);
    let (worst, rms) = grid_error(&f, h);
    assert!(
        rms < 0.08 && worst < 0.25,
        "{model}: {rms} px RMS, {worst} px worst"
    );
    let (false_inliers, missed) = f
        .inliers
        .iter()
        .zip(&truth)
        .fold((0, 0), |(a, b), (&f, &t)| {
            (a + usize::from(f && !t), b + usize::from(!f && t))
        });
    // Outliers are > 5 px off; a 2-D 0.3 px Gaussian passes 1 px with p = e^(-1/0.18) = 0.4 %.
    assert!(
        false_inliers == 0 && missed <= 10,
        "{model}: {false_inliers} {missed}"
    );
    // E|e|² = 2σ², less the tail cut at 1 px.
    assert!(
        (0.36..0.46).contains(&f.rms_error_px),
        "{model}: rms {}",
        f.rms_error_px
    );
    assert!(f.iterations < 300, "{model}: {} iterations", f.iterations);
}

#[test]
fn noisy_homography_with_30_percent_outliers() {
    check_noisy(MotionModel::Homography, &homography());
}

#[test]
fn noisy_affine_with_30_percent_outliers() {
    check_noisy(MotionModel::Affine, &affine_parts().to_matrix());
}

fn pair(from_px: [f64; 2], to_px: [f64; 2]) -> Correspondence {
    Correspondence { from_px, to_px }
}

#[test]
fn collinear_and_coincident_points_are_degenerate() {
    let line: Vec<_> = (0..40)
        .map(|i| f64::from(i) * 13.0)
        .map(|x| pair([x, 0.5 * x + 3.0], [x + 2.0, 0.5 * x + 1.0]))
        .collect();
    let two = [[0.0, 0.0], [50.0, 9.0]];
    let twice: Vec<_> = (0..30).map(|i| pair(two[i % 2], [1.0; 2])).collect();
    for model in [MotionModel::Affine, MotionModel::Homography] {
        for pts in [&line, &twice] {
            let want = MotionError::Degenerate {
                model,
                samples: 2000,
            };
            assert_eq!(fit_motion(pts, &params(model)), Err(want));
        }
    }
    // Three distinct points, repeated: an affine map, but no homography.
    let three = [[10.0, 10.0], [300.0, 40.0], [120.0, 400.0]];
    let a = affine_parts().to_matrix();
    let repeated: Vec<_> = (0..30)
        .map(|i| pair(three[i % 3], map(&a, three[i % 3])))
        .collect();
    let r = fit_motion(&repeated, &params(MotionModel::Homography));
    assert!(matches!(r, Err(MotionError::Degenerate { .. })), "{r:?}");
    assert!(fit_motion(&repeated, &params(MotionModel::Affine)).is_ok());
}

#[test]
fn nearly_collinear_inliers_are_refused() {
    let mut rng = SplitMix64(5);
    let strip: Vec<_> = (0..60)
        .map(|i| [f64::from(i) * 10.0, 200.0 + 0.5 * gauss(&mut rng)])
        .map(|p| pair(p, [p[0] + 3.0, p[1] - 2.0]))
        .collect();
    let r = fit_motion(&strip, &params(MotionModel::Affine));
    assert!(
        matches!(r, Err(MotionError::ThinInliers { inliers: 60, .. })),
        "{r:?}"
    );
}

#[test]
fn too_few_non_finite_and_bad_params_are_named() {
    let (model, mut pts) = (MotionModel::Homography, tracks(&homography(), 20));
    let r = fit_motion(&pts[..3], &params(model));
    let want = MotionError::TooFewCorrespondences {
        model,
        given: 3,
        needed: 4,
    };
    assert_eq!(r, Err(want));
    let r = fit_motion(&[], &params(MotionModel::Affine));
    assert!(matches!(
        r,
        Err(MotionError::TooFewCorrespondences {
            given: 0,
            needed: 3,
            ..
        })
    ));
    // Fewer than min_inliers: no consensus; allowed down to the sample size: exact.
    let r = fit_motion(&pts[..5], &params(model));
    assert!(matches!(
        r,
        Err(MotionError::NoConsensus {
            best_inliers: 5,
            needed: 8,
            ..
        })
    ));
    let few = RansacParams {
        min_inliers: 0,
        ..params(model)
    };
    let f = fit_motion(&pts[..4], &few).unwrap_or_else(|e| panic!("{e}"));
    assert!(f.inlier_count == 4 && f.rms_error_px < 1e-9);

    let good = pts.clone();
    (pts[7].to_px[1], pts[9].from_px[0]) = (f64::NAN, f64::INFINITY);
    let r = fit_motion(&pts, &params(model));
    assert_eq!(
        r,
        Err(MotionError::NonFinite {
            index: 7,
            field: "to_px[1]"
        })
    );
    let r = fit_motion(&pts[8..], &params(model));
    assert_eq!(
        r,
        Err(MotionError::NonFinite {
            index: 1,
            field: "from_px[0]"
        })
    );

    let with = |f: fn(&mut RansacParams)| {
        let mut p = params(model);
        f(&mut p);
        p
    };
    let bad = [
        (
            with(|p| p.inlier_threshold_px = -1.0),
            "inlier_threshold_px",
        ),
        (
            with(|p| p.inlier_threshold_px = f64::NAN),
            "inlier_threshold_px",
        ),
        (with(|p| p.confidence = 1.5), "confidence"),
        (with(|p| p.confidence = 0.0), "confidence"),
        (with(|p| p.max_iterations = 0), "max_iterations"),
    ];
    for (p, name) in bad {
        let r = fit_motion(&good, &p);
        assert!(matches!(&r, Err(MotionError::InvalidParams { field, .. }) if *field == name));
    }
}

#[test]
fn random_tracks_have_no_consensus_and_huge_values_do_not_panic() {
    let pts: Vec<_> = scene(&homography(), 60, 1.0, 0.0)
        .into_iter()
        .map(|(c, _)| c)
        .collect();
    let r = fit_motion(&pts, &params(MotionModel::Homography));
    let Err(MotionError::NoConsensus {
        best_inliers,
        needed: 8,
        total: 60,
        iterations,
        ..
    }) = r
    else {
        panic!("{r:?}")
    };
    assert!((4..8).contains(&best_inliers) && iterations == 2000);
    let huge: Vec<_> = (0..20)
        .map(|i| 1e300 * f64::from(i % 5 + 1) * if i % 2 == 0 { 1.0 } else { -1.0 })
        .enumerate()
        .map(|(i, v)| pair([v, -v * 0.5], [v * 0.7, i as f64]))
        .collect();
    for model in [MotionModel::Affine, MotionModel::Homography] {
        assert!(fit_motion(&huge, &params(model)).is_err());
    }
}

#[test]
fn same_seed_same_fit() {
    let pts: Vec<_> = scene(&homography(), 300, 0.4, 0.5)
        .into_iter()
        .map(|(c, _)| c)
        .collect();
    for model in [MotionModel::Affine, MotionModel::Homography] {
        let a = fit_motion(&pts, &params(model));
        assert!(a.is_ok());
        assert_eq!(a, fit_motion(&pts.clone(), &params(model)));
        let other = fit_motion(
            &pts,
            &RansacParams {
                seed: 99,
                ..params(model)
            },
        );
        assert!(other.is_ok_and(|f| f.iterations > 0));
    }
}

#[test]
fn levenberg_marquardt_converges_to_the_exact_homography() {
    let (h, pts) = (homography(), tracks(&homography(), 40));
    let nf = Normaliser::fit(pts.iter().map(|c| c.from_px)).unwrap_or_else(|| panic!());
    let nt = Normaliser::fit(pts.iter().map(|c| c.to_px)).unwrap_or_else(|| panic!());
    let pairs: Vec<_> = pts
        .iter()
        .map(|c| (nf.apply(c.from_px), nt.apply(c.to_px)))
        .collect();
    let mut want = nt.matrix() * h * nf.inverse();
    want /= want[(2, 2)];
    let mut start = want;
    for (k, d) in [3e-3, -2e-3, 1e-2, 4e-3, 2e-3, -5e-3, 1e-3, -2e-3]
        .iter()
        .enumerate()
    {
        start[(k / 3, k % 3)] += d;
    }
    let (w_from, w_to) = (1.0 / nf.scale, 1.0 / nt.scale);
    let got = refine_lm(start, &pairs, w_from, w_to).unwrap_or_else(|| panic!("no LM"));
    assert!((got - want).abs().max() < 1e-10, "{got} vs {want}");
    let cost = symmetric_transfer(&got, &pairs, w_from, w_to).map(|n| n.0);
    assert!(cost.is_some_and(|c| c < 1e-18), "{cost:?}");
}

#[test]
fn local_affine_is_the_derivative_and_the_horizon_has_no_image() {
    let (model, matrix) = (MotionModel::Homography, homography());
    let f = MotionFit {
        model,
        matrix,
        inliers: vec![],
        inlier_count: 0,
        rms_error_px: 0.0,
        iterations: 0,
    };
    let p = [400.0, 300.0];
    let l = f
        .local_affine(p)
        .unwrap_or_else(|| panic!("no local affine"));
    for d in [[1e-3, 0.0], [0.0, 1e-3], [-7e-4, 5e-4]] {
        let q = [p[0] + d[0], p[1] + d[1]];
        assert!(dist(map(&l, q), map(&matrix, q)) < 1e-9);
    }
    let parts = AffineParts::from_matrix(&l).unwrap_or_else(|| panic!("not affine"));
    assert!((parts.rotation_rad - 0.05).abs() < 0.01 && (parts.scale[0] - 1.04).abs() < 0.1);
    // w = 2e-5 x − 3e-5 y + 1 = 0 at x = 0, y = 1/3e-5.
    assert_eq!(f.apply([0.0, 1.0 / 3e-5]), None);
    assert!(f.apply([0.0, 1.0 / 3e-5 + 1.0]).is_some());
}

#[test]
fn params_read_from_config() {
    let p: RansacParams = toml::from_str("model = \"affine\"\ninlier_threshold_px = 1.5\n")
        .unwrap_or_else(|e| panic!("{e}"));
    let want = RansacParams {
        inlier_threshold_px: 1.5,
        ..RansacParams::new(MotionModel::Affine)
    };
    assert_eq!(p, want);
    assert!(toml::from_str::<RansacParams>("treshold = 1.0\n").is_err());
}
