//! Field checks shared by both transports.

use nalgebra::{Isometry3, Quaternion, Translation3, Unit, UnitQuaternion, UnitVector3, Vector3};

use super::FrameError;
use pinpoint_core::frame::FrameHeader;
use pinpoint_core::sensor::SensorId;

/// How far from 1 the norm of a direction or quaternion may be.
pub const UNIT_TOLERANCE: f64 = 1e-3;

pub fn finite(field: &str, value: f64) -> Result<f64, FrameError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(FrameError::NotFinite {
            field: field.to_owned(),
            value,
        })
    }
}

/// Runs `check` (a pure check that names the field it is given in its error) and builds the
/// field's name with `field` only when the check fails: a frame's hot loops (a LIDAR frame's
/// points, a range image's ranges) would otherwise format a name per value they accept.
pub fn named_on_error<T>(
    field: impl FnOnce() -> String,
    check: impl Fn(&str) -> Result<T, FrameError>,
) -> Result<T, FrameError> {
    check("").or_else(|_| check(&field()))
}

/// Each of `names` paired with its value must be finite; the error names `field.name`.
fn all_finite<const N: usize>(
    field: &str,
    names: [&str; N],
    values: [f64; N],
) -> Result<(), FrameError> {
    match names.iter().zip(values).find(|(_, v)| !v.is_finite()) {
        Some((name, value)) => Err(FrameError::NotFinite {
            field: format!("{field}.{name}"),
            value,
        }),
        None => Ok(()),
    }
}

/// A finite value in [min, max].
pub fn in_range(field: &str, value: f64, min: f64, max: f64) -> Result<f64, FrameError> {
    finite(field, value)?;
    if value < min || value > max {
        return Err(FrameError::OutOfRange {
            field: field.to_owned(),
            value,
            allowed: format!("[{min}, {max}]"),
        });
    }
    Ok(value)
}

/// A finite value in (0, max].
pub fn positive(field: &str, value: f64, max: f64) -> Result<f64, FrameError> {
    finite(field, value)?;
    if value <= 0.0 || value > max {
        return Err(FrameError::OutOfRange {
            field: field.to_owned(),
            value,
            allowed: format!("(0, {max}]"),
        });
    }
    Ok(value)
}

/// A finite 3-vector whose norm is at most `max_norm`.
pub fn vec3(field: &str, v: [f64; 3], max_norm: f64) -> Result<Vector3<f64>, FrameError> {
    all_finite(field, ["x", "y", "z"], v)?;
    let v = Vector3::from(v);
    if v.norm() > max_norm {
        return Err(FrameError::OutOfRange {
            field: field.to_owned(),
            value: v.norm(),
            allowed: format!("norm <= {max_norm}"),
        });
    }
    Ok(v)
}

/// A unit 3-vector (norm within [`UNIT_TOLERANCE`] of 1, then renormalised).
pub fn unit3(field: &str, v: [f64; 3]) -> Result<UnitVector3<f64>, FrameError> {
    let v = vec3(field, v, f64::MAX)?;
    let norm = v.norm();
    if (norm - 1.0).abs() > UNIT_TOLERANCE {
        return Err(FrameError::NotUnit {
            field: field.to_owned(),
            norm,
        });
    }
    Ok(Unit::new_normalize(v))
}

/// A unit quaternion given scalar first (w, x, y, z).
pub fn unit_quat(field: &str, q: [f64; 4]) -> Result<UnitQuaternion<f64>, FrameError> {
    all_finite(field, ["w", "x", "y", "z"], q)?;
    let [w, x, y, z] = q;
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() > UNIT_TOLERANCE {
        return Err(FrameError::NotUnit {
            field: field.to_owned(),
            norm,
        });
    }
    Ok(UnitQuaternion::new_normalize(q))
}

/// Largest lever arm accepted in a sensor's extrinsics, m.
pub const MAX_LEVER_ARM_M: f64 = 100.0;

/// Extrinsics parent <- child from a quaternion and a translation.
pub fn pose(
    field: &str,
    rotation: [f64; 4],
    translation_m: [f64; 3],
) -> Result<Isometry3<f64>, FrameError> {
    let r = unit_quat(&format!("{field}.rotation"), rotation)?;
    let t = vec3(
        &format!("{field}.translation_m"),
        translation_m,
        MAX_LEVER_ARM_M,
    )?;
    Ok(Isometry3::from_parts(Translation3::from(t), r))
}

/// The header, with a checked sensor id.
pub fn header(t_ns: u64, sensor_id: &str, seq: u64) -> Result<FrameHeader, FrameError> {
    let sensor_id = SensorId::new(sensor_id).map_err(|e| FrameError::BadSensorId {
        detail: e.to_string(),
    })?;
    Ok(FrameHeader {
        t_ns,
        sensor_id,
        seq,
    })
}

/// `rows * cols`, or an error naming the field when it overflows or exceeds `max`.
pub fn shape_len(field: &str, rows: u64, cols: u64, max: usize) -> Result<usize, FrameError> {
    match rows.checked_mul(cols) {
        Some(n) if n >= 1 && (n as u128) <= max as u128 => Ok(n as usize),
        _ => Err(FrameError::OutOfRange {
            field: field.to_owned(),
            value: rows as f64 * cols as f64,
            allowed: format!("rows * cols in [1, {max}]"),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn names_the_field() {
        let e = unit3("doppler.beams[1].direction_body", [1.0, 1.0, 0.0]);
        assert!(
            matches!(e, Err(FrameError::NotUnit { ref field, .. }) if field == "doppler.beams[1].direction_body")
        );
        let e = vec3("imu.angular_rate_rad_s", [0.0, f64::NAN, 0.0], 10.0);
        assert!(
            matches!(e, Err(FrameError::NotFinite { ref field, .. }) if field == "imu.angular_rate_rad_s.y")
        );
    }

    #[test]
    fn a_name_built_only_on_error_still_names_the_field() {
        let built = std::cell::Cell::new(0);
        let name = || {
            built.set(built.get() + 1);
            "lidar.points.xyz_m[point 7]".to_owned()
        };
        assert!(named_on_error(name, |f| vec3(f, [1.0, 2.0, 3.0], 10.0)).is_ok());
        assert_eq!(built.get(), 0, "a value that passes builds no name");
        let e = named_on_error(name, |f| vec3(f, [1.0, f64::INFINITY, 3.0], 10.0));
        assert!(
            matches!(e, Err(FrameError::NotFinite { ref field, .. }) if field == "lidar.points.xyz_m[point 7].y")
        );
        let e = named_on_error(name, |f| vec3(f, [10.0, 10.0, 0.0], 10.0));
        assert!(
            matches!(e, Err(FrameError::OutOfRange { ref field, .. }) if field == "lidar.points.xyz_m[point 7]")
        );
        assert_eq!(built.get(), 2);
    }

    proptest! {
        #[test]
        fn any_normalised_vector_is_accepted(x in -1e3f64..1e3, y in -1e3f64..1e3, z in -1e3f64..1e3) {
            let v = Vector3::new(x, y, z);
            prop_assume!(v.norm() > 1e-6);
            let n = v / v.norm();
            prop_assert!(unit3("v", [n.x, n.y, n.z]).is_ok());
        }

        #[test]
        fn any_unit_quaternion_is_accepted(w in -1f64..1.0, x in -1f64..1.0, y in -1f64..1.0, z in -1f64..1.0) {
            let q = Quaternion::new(w, x, y, z);
            prop_assume!(q.norm() > 1e-3);
            let q = q / q.norm();
            prop_assert!(unit_quat("q", [q.w, q.i, q.j, q.k]).is_ok());
        }
    }
}
