//! The demo lander trajectory and its ground truth.
//!
//! Translation: on each map axis a quintic in time joins the start state (position, velocity,
//! zero acceleration) to the end point at rest with zero acceleration, so position, velocity
//! and acceleration are analytic and continuous, also across the end of the descent. With the
//! defaults the lander starts at (-150, 80, 500) m moving at (3, -1.5, -8) m/s, first speeds up
//! its descent a little (to about 11.8 m/s near t = 24 s, accelerations below 0.6 m/s^2), then
//! brakes gently to come to rest at (0, 0, 30) m at t = 60 s. After that it hovers there.
//!
//! Attitude: body z up (nadir sensors look along body -z), yaw turning at a constant rate with
//! a small sinusoidal roll and pitch wobble; `R = Rz(yaw) Ry(pitch) Rx(roll)` rotates body ->
//! map. The wobble and the yaw carry on while hovering. The angular rate is the matching
//! analytic body rate.
//!
//! Gravity is lunar, [`LUNAR_GRAVITY_M_S2`] along map -z.

use nalgebra::{UnitQuaternion, Vector3};

/// Lunar surface gravity, m/s^2.
pub const LUNAR_GRAVITY_M_S2: f64 = 1.62;

/// Gravity in the map frame (down), m/s^2.
pub fn gravity_map_m_s2() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -LUNAR_GRAVITY_M_S2)
}

/// The true state of the lander at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthState {
    pub t_ns: u64,
    pub position_map_m: Vector3<f64>,
    pub velocity_map_m_s: Vector3<f64>,
    /// Kinematic acceleration (not specific force), m/s^2.
    pub acceleration_map_m_s2: Vector3<f64>,
    /// body -> map.
    pub attitude: UnitQuaternion<f64>,
    pub angular_rate_body_rad_s: Vector3<f64>,
}

/// A smooth powered descent to a hover point.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoDescent {
    pub start_position_map_m: Vector3<f64>,
    pub start_velocity_map_m_s: Vector3<f64>,
    /// Where the lander comes to rest (and hovers).
    pub end_position_map_m: Vector3<f64>,
    /// Time from start to rest, s (clamped to at least 1 s).
    pub duration_s: f64,
    /// Yaw at t = 0, radians from map east toward north (body x along east at 0).
    pub initial_yaw_rad: f64,
    pub yaw_rate_rad_s: f64,
    pub roll_amplitude_rad: f64,
    pub roll_period_s: f64,
    pub pitch_amplitude_rad: f64,
    pub pitch_period_s: f64,
}

impl Default for DemoDescent {
    fn default() -> Self {
        DemoDescent {
            start_position_map_m: Vector3::new(-150.0, 80.0, 500.0),
            start_velocity_map_m_s: Vector3::new(3.0, -1.5, -8.0),
            end_position_map_m: Vector3::new(0.0, 0.0, 30.0),
            duration_s: 60.0,
            initial_yaw_rad: 0.0,
            yaw_rate_rad_s: 0.5_f64.to_radians(),
            roll_amplitude_rad: 1.5_f64.to_radians(),
            roll_period_s: 17.0,
            pitch_amplitude_rad: 1.0_f64.to_radians(),
            pitch_period_s: 23.0,
        }
    }
}

/// One axis: `x(s) = x0 + v0 T s + c3 s^3 + c4 s^4 + c5 s^5`, `s = t / T`.
#[derive(Debug, Clone, Copy)]
struct Quintic {
    x0: f64,
    v0: f64,
    c3: f64,
    c4: f64,
    c5: f64,
    x1: f64,
    duration_s: f64,
}

impl Quintic {
    /// From (x0, v0, a0 = 0) to (x1, 0, 0) in `duration_s`.
    fn new(x0: f64, v0: f64, x1: f64, duration_s: f64) -> Self {
        let e = x1 - x0 - v0 * duration_s;
        let v = -v0 * duration_s;
        Quintic {
            x0,
            v0,
            c3: 10.0 * e - 4.0 * v,
            c4: 7.0 * v - 15.0 * e,
            c5: 6.0 * e - 3.0 * v,
            x1,
            duration_s,
        }
    }

    /// (position, velocity, acceleration) at `t_s >= 0`.
    fn at(&self, t_s: f64) -> (f64, f64, f64) {
        if t_s >= self.duration_s {
            return (self.x1, 0.0, 0.0);
        }
        let t_s = t_s.max(0.0);
        let big_t = self.duration_s;
        let s = t_s / big_t;
        let (s2, s3) = (s * s, s * s * s);
        let x = self.x0 + self.v0 * t_s + self.c3 * s3 + self.c4 * s3 * s + self.c5 * s3 * s2;
        let v =
            self.v0 + (3.0 * self.c3 * s2 + 4.0 * self.c4 * s3 + 5.0 * self.c5 * s3 * s) / big_t;
        let a = (6.0 * self.c3 * s + 12.0 * self.c4 * s2 + 20.0 * self.c5 * s3) / (big_t * big_t);
        (x, v, a)
    }
}

impl DemoDescent {
    /// Ground truth at mission time `t_ns`.
    pub fn truth(&self, t_ns: u64) -> TruthState {
        let t_s = t_ns as f64 * 1e-9;
        let duration = if self.duration_s.is_finite() {
            self.duration_s.max(1.0)
        } else {
            60.0
        };
        let (p0, v0, p1) = (
            &self.start_position_map_m,
            &self.start_velocity_map_m_s,
            &self.end_position_map_m,
        );
        let axis = |x0: f64, v0: f64, x1: f64| Quintic::new(x0, v0, x1, duration).at(t_s);
        let (xe, ve, ae) = axis(p0.x, v0.x, p1.x);
        let (xn, vn, an) = axis(p0.y, v0.y, p1.y);
        let (xu, vu, au) = axis(p0.z, v0.z, p1.z);
        let position = Vector3::new(xe, xn, xu);
        let velocity = Vector3::new(ve, vn, vu);
        let acceleration = Vector3::new(ae, an, au);
        let (attitude, angular_rate_body_rad_s) = self.attitude(t_s);
        TruthState {
            t_ns,
            position_map_m: position,
            velocity_map_m_s: velocity,
            acceleration_map_m_s2: acceleration,
            attitude,
            angular_rate_body_rad_s,
        }
    }

    /// Attitude (body -> map) and body angular rate at `t_s`.
    fn attitude(&self, t_s: f64) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let wobble = |amplitude: f64, period_s: f64| {
            if period_s.is_finite() && period_s > 0.0 {
                let w = std::f64::consts::TAU / period_s;
                (amplitude * (w * t_s).sin(), amplitude * w * (w * t_s).cos())
            } else {
                (0.0, 0.0)
            }
        };
        let (roll, roll_rate) = wobble(self.roll_amplitude_rad, self.roll_period_s);
        let (pitch, pitch_rate) = wobble(self.pitch_amplitude_rad, self.pitch_period_s);
        let yaw = self.initial_yaw_rad + self.yaw_rate_rad_s * t_s;
        let yaw_rate = self.yaw_rate_rad_s;
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
        // Body rates of Z-Y-X Euler angles.
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let rate = Vector3::new(
            roll_rate - yaw_rate * sp,
            pitch_rate * cr + yaw_rate * cp * sr,
            -pitch_rate * sr + yaw_rate * cp * cr,
        );
        (q, rate)
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;

    const NS: f64 = 1e9;

    #[test]
    fn starts_and_ends_where_it_should() {
        let d = DemoDescent::default();
        let s = d.truth(0);
        assert!((s.position_map_m - Vector3::new(-150.0, 80.0, 500.0)).norm() < 1e-12);
        assert!((s.velocity_map_m_s - Vector3::new(3.0, -1.5, -8.0)).norm() < 1e-12);
        let end = d.truth(60_000_000_000);
        assert!((end.position_map_m - Vector3::new(0.0, 0.0, 30.0)).norm() < 1e-9);
        assert!(end.velocity_map_m_s.norm() < 1e-9 && end.acceleration_map_m_s2.norm() < 1e-9);
        let hover = d.truth(90_000_000_000);
        assert_eq!(hover.position_map_m, end.position_map_m);
        // Just before the end the state is already close to rest: no jump.
        let before = d.truth(59_990_000_000);
        assert!((before.position_map_m - end.position_map_m).norm() < 1e-4);
        assert!(before.velocity_map_m_s.norm() < 1e-3 && before.acceleration_map_m_s2.norm() < 0.1);
    }

    #[test]
    fn descent_is_gentle_and_monotone() {
        let d = DemoDescent::default();
        let mut last_up = f64::INFINITY;
        for i in 0..=600 {
            let s = d.truth(i * 100_000_000);
            assert!(s.position_map_m.z < last_up || i == 600, "climbs at {i}");
            last_up = s.position_map_m.z;
            assert!(s.velocity_map_m_s.norm() < 13.0, "{}", s.velocity_map_m_s);
            assert!(
                s.acceleration_map_m_s2.norm() < 1.0,
                "{}",
                s.acceleration_map_m_s2
            );
        }
    }

    #[test]
    fn velocity_and_acceleration_are_the_derivatives_of_position() {
        let d = DemoDescent::default();
        let h_ns = 1_000_000u64; // 1 ms
        for &t in &[1.0, 13.7, 30.0, 45.2, 59.0] {
            let t_ns = (t * NS) as u64;
            let (a, b, c) = (d.truth(t_ns - h_ns), d.truth(t_ns), d.truth(t_ns + h_ns));
            let h = h_ns as f64 / NS;
            let v_fd = (c.position_map_m - a.position_map_m) / (2.0 * h);
            let a_fd = (c.position_map_m - 2.0 * b.position_map_m + a.position_map_m) / (h * h);
            assert!(
                (v_fd - b.velocity_map_m_s).norm() < 1e-6,
                "{v_fd} vs {}",
                b.velocity_map_m_s
            );
            assert!(
                (a_fd - b.acceleration_map_m_s2).norm() < 1e-3,
                "{a_fd} vs {}",
                b.acceleration_map_m_s2
            );
        }
    }

    #[test]
    fn angular_rate_matches_the_attitude_derivative() {
        let d = DemoDescent::default();
        for &t in &[0.0, 4.25, 10.0, 33.0, 70.0] {
            let t_ns = (t * NS) as u64;
            let h_ns = 1_000_000u64;
            let q0 = d.truth(t_ns).attitude;
            let q1 = d.truth(t_ns + h_ns).attitude;
            // q1 = q0 * exp(w dt): the body-frame increment.
            let w_fd = (q0.inverse() * q1).scaled_axis() / (h_ns as f64 / NS);
            let w = d.truth(t_ns + h_ns / 2).angular_rate_body_rad_s;
            assert!((w_fd - w).norm() < 1e-7, "{w_fd} vs {w} at {t}");
        }
    }

    #[test]
    fn body_z_stays_near_up_and_yaw_turns() {
        let d = DemoDescent::default();
        for i in 0..=1000 {
            let s = d.truth(i * 100_000_000);
            let z_map = s.attitude * Vector3::z();
            assert!(
                z_map.z.acos() < 2.0_f64.to_radians(),
                "tilt {}",
                z_map.z.acos().to_degrees()
            );
            assert!((s.attitude.norm() - 1.0).abs() < 1e-12);
        }
        let x20 = d.truth(20_000_000_000).attitude * Vector3::x();
        let heading = x20.y.atan2(x20.x).to_degrees();
        assert!((heading - 10.0).abs() < 0.5, "{heading}");
    }
}
