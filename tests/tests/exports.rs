//! The file exports end to end: `GET /api/v1/dem.tif`, `/api/v1/hazard.tif`, `/api/v1/dem.png`,
//! `/api/v1/hazard.png?layer=` of a real pinpointd (`--demo`, as tests/dem.rs), read back with
//! pinpoint-sim's GeoTIFF and PNG readers and compared with the JSON `/api/v1/dem`; the 503
//! before any fusion and the 400s; and `pinpoint fetch-dem` writing the same bytes over gRPC.

#![allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]

use std::process::Command;
use std::time::Duration;

use pinpoint_e2e::{Pinpointd, binary, count, eventually};
use pinpoint_sim::io;

/// An HTTP answer: status, headers, body.
struct Got {
    status: u16,
    headers: reqwest::header::HeaderMap,
    body: Vec<u8>,
}

impl Got {
    fn header(&self, name: &str) -> &str {
        self.headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or_else(|| panic!("no {name} header in {:?}", self.headers))
    }

    fn t_ns(&self) -> u64 {
        self.header("x-pinpoint-t-ns").parse().unwrap()
    }

    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!("{e}: {}", String::from_utf8_lossy(&self.body));
        })
    }
}

async fn get(pd: &Pinpointd, path: &str) -> Got {
    let r = reqwest::get(pd.http_url(path))
        .await
        .unwrap_or_else(|e| panic!("GET {path}: {e}"));
    Got {
        status: r.status().as_u16(),
        headers: r.headers().clone(),
        body: r.bytes().await.unwrap().to_vec(),
    }
}

/// The GDAL band descriptions a GeoTIFF carries (its GDAL_METADATA XML).
fn band_names(tif: &[u8]) -> Vec<String> {
    let text = String::from_utf8_lossy(tif);
    text.split("role=\"description\">")
        .skip(1)
        .filter_map(|s| s.split('<').next().map(str::to_owned))
        .collect()
}

fn pinpoint(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(binary("pinpoint"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A float from canonical JSON: a number, or "NaN".
fn f32_of(v: &serde_json::Value) -> f32 {
    match v {
        serde_json::Value::Number(n) => n.as_f64().unwrap() as f32,
        serde_json::Value::String(s) => s.parse().unwrap(),
        _ => panic!("not a float: {v}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn exports_answer_503_before_any_fusion_and_400_on_bad_requests() {
    let pd = Pinpointd::start("exports-none", &[]);
    for path in [
        "/api/v1/dem.tif",
        "/api/v1/dem.png",
        "/api/v1/hazard.tif",
        "/api/v1/hazard.png?layer=slope",
    ] {
        let g = get(&pd, path).await;
        assert_eq!(g.status, 503, "{path}");
        let body = g.json();
        assert_eq!(body["error"], "unavailable", "{path}: {body}");
        assert!(!body["reason"].as_str().unwrap().is_empty(), "{body}");
    }
    let g = get(&pd, "/api/v1/hazard.png?layer=nope").await;
    assert_eq!(g.status, 400);
    let reason = g.json()["reason"].as_str().unwrap().to_owned();
    assert!(
        reason.contains("nope") && reason.contains("slope, tilt"),
        "{reason}"
    );
    let g = get(&pd, "/api/v1/hazard.tif?layer=slope,nope").await;
    assert_eq!(g.status, 400);
    let g = get(&pd, "/api/v1/hazard.png").await;
    assert_eq!(g.status, 400);
    assert!(
        g.json()["reason"].as_str().unwrap().contains("elevation"),
        "the valid layers are listed"
    );
    let g = get(&pd, "/api/v1/dem.tif?band=1").await;
    assert_eq!(g.status, 400);
    let g = get(&pd, "/api/v1/nothing").await;
    assert_eq!(g.status, 404);
    assert!(
        g.json()["reason"]
            .as_str()
            .unwrap()
            .contains("/api/v1/dem.tif"),
        "the listing names the exports"
    );
    // fetch-dem says why, with exit 1 (the server answered with an error).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dem.tif");
    let (code, _, err) = pinpoint(&[
        "fetch-dem",
        "--server",
        &pd.grpc_url(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("unavailable"), "{err}");
    assert!(!out.exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fused_dem_and_hazard_layers_download_as_geotiff_and_png() {
    let pd = Pinpointd::start("exports", &["--demo"]);
    // A DEM tif and the JSON DEM of the same map (the rolling map moves on: retry until the
    // two carry one mission time).
    let p = &pd;
    let (tif, json) = eventually(
        Duration::from_secs(90),
        "a DEM tif and JSON of one map",
        move || {
            let pd = p;
            async move {
                let tif = get(pd, "/api/v1/dem.tif").await;
                if tif.status != 200 {
                    return None;
                }
                // Wait for a map with LIDAR sigma (cells of 2+ returns), so that band 2 is tested.
                let raster = io::geotiff_from_bytes(&tif.body).ok()?;
                raster
                    .band(1)?
                    .iter()
                    .any(|v| v.is_finite())
                    .then_some(())?;
                let json = get(pd, "/api/v1/dem").await;
                (json.status == 200 && count(&json.json()["tNs"]) == tif.t_ns())
                    .then(|| (tif, json.json()))
            }
        },
    )
    .await;
    assert_eq!(tif.header("content-type"), "image/tiff");
    assert_eq!(
        tif.header("content-disposition"),
        "attachment; filename=\"dem.tif\""
    );
    let raster = io::geotiff_from_bytes(&tif.body).unwrap();
    let g = &json["geometry"];
    let (rows, cols) = (g["rows"].as_u64().unwrap(), g["cols"].as_u64().unwrap());
    assert_eq!(raster.geometry.rows as u64, rows);
    assert_eq!(raster.geometry.cols as u64, cols);
    assert_eq!(
        raster.geometry.cell_size_m,
        g["cellSizeM"].as_f64().unwrap()
    );
    assert_eq!(
        raster.geometry.origin_east_m,
        g["originEastM"].as_f64().unwrap_or(0.0)
    );
    assert_eq!(
        raster.geometry.origin_north_m,
        g["originNorthM"].as_f64().unwrap_or(0.0)
    );
    assert_eq!(band_names(&tif.body), ["elevation", "sigma"]);
    assert_eq!(raster.bands.len(), 2);
    let elevation = json["elevationM"].as_array().unwrap();
    let sigma = json["sigmaM"].as_array().unwrap();
    assert_eq!(elevation.len() as u64, rows * cols);
    let (mut finite, mut with_sigma) = (0, 0);
    for (i, (e, s)) in elevation.iter().zip(sigma).enumerate() {
        let (a, b) = (raster.bands[0][i], f32_of(e));
        assert!(a == b || (a.is_nan() && b.is_nan()), "cell {i}: {a} vs {b}");
        let (a, b) = (raster.bands[1][i], f32_of(s));
        assert!(
            a == b || (a.is_nan() && b.is_nan()),
            "sigma {i}: {a} vs {b}"
        );
        finite += usize::from(raster.bands[0][i].is_finite());
        with_sigma += usize::from(a.is_finite());
    }
    assert!(finite > 100, "only {finite} cells have an elevation");
    assert!(with_sigma > 0);
    eprintln!(
        "dem.tif: {rows} x {cols}, {finite} cells with an elevation, {with_sigma} with a sigma, {} bytes",
        tif.body.len()
    );

    // The hillshade has the grid's size.
    let png = get(&pd, "/api/v1/dem.png").await;
    assert_eq!(png.status, 200);
    assert_eq!(png.header("content-type"), "image/png");
    assert_eq!(
        png.header("content-disposition"),
        "attachment; filename=\"dem.png\""
    );
    let img = io::png_from_bytes(&png.body).unwrap();
    assert_eq!((img.width as u64, img.height as u64), (cols, rows));

    // Every hazard layer as a named band, once the first assessment is done.
    let hazard = eventually(Duration::from_secs(60), "hazard.tif", move || {
        let pd = p;
        async move {
            let g = get(pd, "/api/v1/hazard.tif").await;
            (g.status == 200).then_some(g)
        }
    })
    .await;
    assert_eq!(hazard.header("content-type"), "image/tiff");
    assert_eq!(
        hazard.header("content-disposition"),
        "attachment; filename=\"hazard.tif\""
    );
    let names = band_names(&hazard.body);
    // Every layer; illumination only with a sun (the default config has the [state] sun).
    let with_sun = names.iter().any(|n| n == "illumination");
    let expected: Vec<&str> = pinpoint_core::hazard::layers::LAYERS
        .iter()
        .map(|(n, _)| *n)
        .filter(|n| with_sun || *n != "illumination")
        .collect();
    assert_eq!(names, expected);
    let layers = io::geotiff_from_bytes(&hazard.body).unwrap();
    assert_eq!(layers.bands.len(), expected.len());
    assert_eq!(layers.geometry.rows as u64, rows);
    let sub = get(&pd, "/api/v1/hazard.tif?layer=slope,safe").await;
    assert_eq!(sub.status, 200);
    assert_eq!(band_names(&sub.body), ["slope", "safe"]);

    let slope = get(&pd, "/api/v1/hazard.png?layer=slope").await;
    assert_eq!(slope.status, 200);
    assert_eq!(slope.header("content-type"), "image/png");
    assert_eq!(
        slope.header("content-disposition"),
        "attachment; filename=\"hazard-slope.png\""
    );
    assert_eq!(slope.header("x-pinpoint-unit"), "deg");
    let range: Vec<f64> = slope
        .header("x-pinpoint-range")
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(range.len() == 2 && 0.0 <= range[0] && range[0] <= range[1] && range[1] <= 90.0);
    let img = io::png_from_bytes(&slope.body).unwrap();
    assert_eq!((img.width as u64, img.height as u64), (cols, rows));
    let g = get(&pd, "/api/v1/hazard.png?layer=bogus").await;
    assert_eq!(g.status, 400);
    assert!(
        g.json()["reason"].as_str().unwrap().contains("safety"),
        "lists the valid layers"
    );

    // `pinpoint fetch-dem` writes the bytes dem.tif serves for the same map.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dem.tif");
    let out_s = out.to_str().unwrap().to_owned();
    let grpc = pd.grpc_url();
    let (out_r, out_sr, grpc_r) = (&out, &out_s, &grpc);
    let (fetched, served) =
        eventually(Duration::from_secs(60), "fetch-dem of one map", move || {
            let (pd, out, out_s, grpc) = (p, out_r, out_sr, grpc_r);
            async move {
                let (code, stdout, err) =
                    pinpoint(&["fetch-dem", "--server", grpc, "--out", out_s]);
                assert_eq!(code, 0, "{err}");
                let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
                assert_eq!(summary["bands"], serde_json::json!(["elevation", "sigma"]));
                let served = get(pd, "/api/v1/dem.tif").await;
                (summary["t_ns"].as_u64() == Some(served.t_ns()))
                    .then(|| (std::fs::read(out).unwrap(), served.body))
            }
        })
        .await;
    assert!(
        fetched == served,
        "fetch-dem wrote other bytes than dem.tif"
    );

    // --hazard and --png.
    let hz = dir.path().join("hazard.tif");
    let (code, _, err) = pinpoint(&[
        "fetch-dem",
        "--server",
        &grpc,
        "--out",
        hz.to_str().unwrap(),
        "--hazard",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(band_names(&std::fs::read(&hz).unwrap()), expected);
    let shade = dir.path().join("dem.png");
    let (code, _, err) = pinpoint(&[
        "fetch-dem",
        "--server",
        &grpc,
        "--out",
        shade.to_str().unwrap(),
        "--png",
    ]);
    assert_eq!(code, 0, "{err}");
    let img = io::read_png(&shade).unwrap();
    assert_eq!((img.width as u64, img.height as u64), (cols, rows));
    let (code, _, err) = pinpoint(&[
        "fetch-dem",
        "--server",
        &grpc,
        "--out",
        shade.to_str().unwrap(),
        "--png",
        "--hazard",
    ]);
    assert_eq!(code, 2, "--hazard --png without --layer: {err}");
}
