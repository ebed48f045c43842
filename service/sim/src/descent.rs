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

/// A point the lander passes at a given time, with zero acceleration there.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Mission time, s.
    pub t_s: f64,
    pub position_map_m: Vector3<f64>,
    pub velocity_map_m_s: Vector3<f64>,
}

/// A smooth powered descent to a hover point.
///
/// With two or more `waypoints` the translation follows them instead of the start/end pair:
/// between consecutive waypoints each axis is the quintic that matches position and velocity
/// at both ends with zero acceleration there (so position, velocity and acceleration stay
/// continuous); before the first waypoint the lander is at its state, after the last it holds
/// the last position at rest (the last waypoint's velocity is taken as zero).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// Waypoints in time order; fewer than two: the start/end descent above.
    pub waypoints: Vec<Waypoint>,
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
            waypoints: Vec::new(),
        }
    }
}

impl DemoDescent {
    /// A landing from 2 km: approach and braking (0-70 s, from 2000 m and 50 m/s to 120 m),
    /// hover over the planned site (80-88 s), a 60 m divert to a safer one (88-103 s), and the
    /// terminal descent at 1 m/s or less to touchdown at `touchdown_map_m` (the body origin
    /// at touchdown, i.e. the ground plus the leg height) at 135 s.
    pub fn from_two_km(touchdown_map_m: Vector3<f64>) -> Self {
        let site = touchdown_map_m;
        let planned = site + Vector3::new(-48.0, 36.0, 0.0);
        let up = |v: Vector3<f64>, h: f64| Vector3::new(v.x, v.y, site.z + h);
        let w = |t_s: f64, position_map_m: Vector3<f64>, velocity_map_m_s: Vector3<f64>| Waypoint {
            t_s,
            position_map_m,
            velocity_map_m_s,
        };
        DemoDescent {
            waypoints: vec![
                w(
                    0.0,
                    up(planned + Vector3::new(-1400.0, 560.0, 0.0), 2000.0),
                    Vector3::new(30.0, -12.0, -38.0),
                ),
                w(
                    45.0,
                    up(planned + Vector3::new(-160.0, 64.0, 0.0), 420.0),
                    Vector3::new(7.0, -2.8, -14.0),
                ),
                w(
                    70.0,
                    up(planned + Vector3::new(-10.0, 4.0, 0.0), 120.0),
                    Vector3::new(0.8, -0.3, -4.0),
                ),
                w(80.0, up(planned, 100.0), Vector3::zeros()),
                w(88.0, up(planned, 100.0), Vector3::zeros()),
                w(103.0, up(site, 95.0), Vector3::zeros()),
                w(110.0, up(site, 90.0), Vector3::new(0.0, 0.0, -2.5)),
                w(140.0, up(site, 10.0), Vector3::new(0.0, 0.0, -1.0)),
                w(150.0, up(site, 0.0), Vector3::zeros()),
            ],
            ..DemoDescent::default()
        }
    }

    /// The translation at `t_s` from the waypoints (at least two).
    fn along_waypoints(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let (Some(first), Some(last)) = (self.waypoints.first(), self.waypoints.last()) else {
            return (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        };
        if t_s <= first.t_s {
            return (
                first.position_map_m,
                first.velocity_map_m_s,
                Vector3::zeros(),
            );
        }
        if t_s >= last.t_s {
            return (last.position_map_m, Vector3::zeros(), Vector3::zeros());
        }
        let n = self.waypoints.len();
        for (i, pair) in self.waypoints.windows(2).enumerate() {
            let (Some(a), Some(b)) = (pair.first(), pair.get(1)) else {
                continue;
            };
            if t_s < b.t_s {
                let duration = (b.t_s - a.t_s).max(1e-9);
                let v1 = if i + 2 == n {
                    Vector3::zeros()
                } else {
                    b.velocity_map_m_s
                };
                let (p0, v0, p1) = (a.position_map_m, a.velocity_map_m_s, b.position_map_m);
                let axis = |x0: f64, v0: f64, x1: f64, v1: f64| {
                    Quintic::between(x0, v0, x1, v1, duration).at(t_s - a.t_s)
                };
                let e = axis(p0.x, v0.x, p1.x, v1.x);
                let n_ = axis(p0.y, v0.y, p1.y, v1.y);
                let u = axis(p0.z, v0.z, p1.z, v1.z);
                return (
                    Vector3::new(e.0, n_.0, u.0),
                    Vector3::new(e.1, n_.1, u.1),
                    Vector3::new(e.2, n_.2, u.2),
                );
            }
        }
        (last.position_map_m, Vector3::zeros(), Vector3::zeros())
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
    v1: f64,
    duration_s: f64,
}

impl Quintic {
    /// From (x0, v0, a0 = 0) to (x1, 0, 0) in `duration_s`.
    fn new(x0: f64, v0: f64, x1: f64, duration_s: f64) -> Self {
        Self::between(x0, v0, x1, 0.0, duration_s)
    }

    /// From (x0, v0, 0) to (x1, v1, 0) in `duration_s`: with `E = x1 - x0 - v0 T` and
    /// `V = (v1 - v0) T` the conditions at s = 1 give `c3 = 10E - 4V`, `c4 = 7V - 15E`,
    /// `c5 = 6E - 3V`.
    fn between(x0: f64, v0: f64, x1: f64, v1: f64, duration_s: f64) -> Self {
        let e = x1 - x0 - v0 * duration_s;
        let v = (v1 - v0) * duration_s;
        Quintic {
            x0,
            v0,
            c3: 10.0 * e - 4.0 * v,
            c4: 7.0 * v - 15.0 * e,
            c5: 6.0 * e - 3.0 * v,
            x1,
            v1,
            duration_s,
        }
    }

    /// (position, velocity, acceleration) at `t_s >= 0`; after the end, moving on at `v1`.
    fn at(&self, t_s: f64) -> (f64, f64, f64) {
        if t_s >= self.duration_s {
            return (self.x1 + self.v1 * (t_s - self.duration_s), self.v1, 0.0);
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
        if self.waypoints.len() >= 2 {
            let (position, velocity, acceleration) = self.along_waypoints(t_s);
            let (attitude, angular_rate_body_rad_s) = self.attitude(t_s);
            return TruthState {
                t_ns,
                position_map_m: position,
                velocity_map_m_s: velocity,
                acceleration_map_m_s2: acceleration,
                attitude,
                angular_rate_body_rad_s,
            };
        }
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

    #[test]
    fn two_km_landing_passes_its_waypoints_smoothly_and_touches_down() {
        let site = Vector3::new(40.0, -20.0, 3.0);
        let d = DemoDescent::from_two_km(site);
        let at = |t_s: f64| d.truth((t_s * NS) as u64);
        assert!((at(0.0).position_map_m.z - 2003.0).abs() < 1e-9);
        for w in &d.waypoints {
            let s = at(w.t_s);
            assert!(
                (s.position_map_m - w.position_map_m).norm() < 1e-6,
                "{}",
                w.t_s
            );
        }
        // Touchdown at rest, and it stays there.
        for t in [150.0, 200.0] {
            let s = at(t);
            assert!((s.position_map_m - site).norm() < 1e-9 && s.velocity_map_m_s.norm() < 1e-9);
        }
        // Continuity and the derivatives, sampled across every waypoint.
        let dt = 1e-3;
        let mut t = 0.5;
        while t < 150.0 {
            let (a, b, c) = (at(t - dt), at(t), at(t + dt));
            let v_fd = (c.position_map_m - a.position_map_m) / (2.0 * dt);
            let a_fd = (c.velocity_map_m_s - a.velocity_map_m_s) / (2.0 * dt);
            assert!((v_fd - b.velocity_map_m_s).norm() < 1e-3, "v at {t}");
            assert!((a_fd - b.acceleration_map_m_s2).norm() < 1e-2, "a at {t}");
            // A lander's engine, not a rocket sled: accelerations stay below 3 m/s^2.
            assert!(
                b.acceleration_map_m_s2.norm() < 3.0,
                "{} at {t}",
                b.acceleration_map_m_s2.norm()
            );
            t += 0.25;
        }
        // The terminal descent is slow.
        assert!(at(145.0).velocity_map_m_s.norm() < 1.5);
    }
}
