//! Small f64 vector / quaternion / matrix helpers. Kept local (instead of a linear-algebra crate)
//! so that the BVH Euler conventions are spelled out in one place.

use std::ops::{Add, Mul, Neg, Sub};

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vec3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Vec3 {
    pub const ZERO: Vec3 = Vec3::new(0.0, 0.0, 0.0);
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Vec3 { x, y, z }
    }
    pub fn from_array(a: [f64; 3]) -> Self {
        Vec3::new(a[0], a[1], a[2])
    }
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
    pub fn dot(self, o: Vec3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    pub fn cross(self, o: Vec3) -> Vec3 {
        Vec3::new(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    pub fn length(self) -> f64 {
        self.dot(self).sqrt()
    }
    pub fn scale(self, s: f64) -> Vec3 {
        Vec3::new(self.x * s, self.y * s, self.z * s)
    }
    pub fn lerp(self, o: Vec3, t: f64) -> Vec3 {
        self + (o - self).scale(t)
    }
    pub fn distance(self, o: Vec3) -> f64 {
        (self - o).length()
    }
}

impl Add for Vec3 {
    type Output = Vec3;
    fn add(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for Vec3 {
    type Output = Vec3;
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Neg for Vec3 {
    type Output = Vec3;
    fn neg(self) -> Vec3 {
        Vec3::new(-self.x, -self.y, -self.z)
    }
}

/// Rotation matrix, row-major: `m[r][c]`. Acts on column vectors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mat3 {
    pub m: [[f64; 3]; 3],
}

impl Mat3 {
    pub const IDENTITY: Mat3 = Mat3 { m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] };

    pub fn diag(d: [f64; 3]) -> Mat3 {
        Mat3 { m: [[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]] }
    }

    /// Elementary rotation about one axis (0 = x, 1 = y, 2 = z) by `angle` radians.
    pub fn axis_rotation(axis: usize, angle: f64) -> Mat3 {
        let (s, c) = angle.sin_cos();
        let m = match axis {
            0 => [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
            1 => [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
            _ => [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        };
        Mat3 { m }
    }

    pub fn rot_y(angle: f64) -> Mat3 {
        Mat3::axis_rotation(1, angle)
    }

    pub fn transpose(&self) -> Mat3 {
        let m = &self.m;
        Mat3 { m: [[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]] }
    }

    pub fn col(&self, c: usize) -> Vec3 {
        Vec3::new(self.m[0][c], self.m[1][c], self.m[2][c])
    }

    pub fn from_cols(a: Vec3, b: Vec3, c: Vec3) -> Mat3 {
        Mat3 { m: [[a.x, b.x, c.x], [a.y, b.y, c.y], [a.z, b.z, c.z]] }
    }

    pub fn mul_vec(&self, v: Vec3) -> Vec3 {
        let m = &self.m;
        Vec3::new(
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        )
    }

    /// The first two columns, the continuous 6D representation of Zhou et al. 2019:
    /// `[c0.x, c0.y, c0.z, c1.x, c1.y, c1.z]`.
    pub fn to_6d(&self) -> [f64; 6] {
        let a = self.col(0);
        let b = self.col(1);
        [a.x, a.y, a.z, b.x, b.y, b.z]
    }

    /// Inverse of [`Mat3::to_6d`] for arbitrary (noisy) input: Gram–Schmidt on the two columns,
    /// third column by cross product. Degenerate input falls back to the identity's axes.
    pub fn from_6d(v: &[f64]) -> Mat3 {
        let get = |i: usize| v.get(i).copied().unwrap_or(0.0);
        let a = Vec3::new(get(0), get(1), get(2));
        let b = Vec3::new(get(3), get(4), get(5));
        let la = a.length();
        let c0 = if la > 1e-12 { a.scale(1.0 / la) } else { Vec3::new(1.0, 0.0, 0.0) };
        let b_orth = b - c0.scale(c0.dot(b));
        let lb = b_orth.length();
        let c1 = if lb > 1e-12 {
            b_orth.scale(1.0 / lb)
        } else {
            // Any unit vector orthogonal to c0.
            let helper = if c0.x.abs() < 0.9 { Vec3::new(1.0, 0.0, 0.0) } else { Vec3::new(0.0, 1.0, 0.0) };
            let h = helper - c0.scale(c0.dot(helper));
            h.scale(1.0 / h.length())
        };
        Mat3::from_cols(c0, c1, c0.cross(c1))
    }

    /// Rotation from Euler angles (radians) applied in BVH channel order: for channels
    /// `Zrotation Xrotation Yrotation` the matrix is `Rz * Rx * Ry` (each rotation about the
    /// already-rotated axes, i.e. intrinsic), which is how every BVH consumer reads them.
    pub fn from_euler(order: [usize; 3], angles: [f64; 3]) -> Mat3 {
        Mat3::axis_rotation(order[0], angles[0])
            * Mat3::axis_rotation(order[1], angles[1])
            * Mat3::axis_rotation(order[2], angles[2])
    }

    /// Inverse of [`Mat3::from_euler`] for the six Tait–Bryan orders (three distinct axes).
    /// Returns the angles in channel order. At gimbal lock the last angle is set to zero.
    pub fn to_euler(&self, order: [usize; 3]) -> [f64; 3] {
        let [i, j, k] = order;
        // Parity: +1 for cyclic orders (x->y->z), -1 otherwise.
        let sign = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
        let m = &self.m;
        // For R = Ri(a) Rj(b) Rk(c): m[i][k] = sign * sin(b).
        let sb = (sign * m[i][k]).clamp(-1.0, 1.0);
        let b = sb.asin();
        if sb.abs() < 1.0 - 1e-12 {
            let a = (-sign * m[j][k]).atan2(m[k][k]);
            let c = (-sign * m[i][j]).atan2(m[i][i]);
            [a, b, c]
        } else {
            // Gimbal lock: only a combination of a and c is defined; put it all in a.
            let a = (sign * m[k][j]).atan2(m[j][j]);
            [a, b, 0.0]
        }
    }

    /// Rotation by `angle` radians about `axis` (any length; a zero axis gives the identity).
    pub fn from_axis_angle(axis: Vec3, angle: f64) -> Mat3 {
        let l = axis.length();
        if l < 1e-12 {
            return Mat3::IDENTITY;
        }
        let Vec3 { x, y, z } = axis.scale(1.0 / l);
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        Mat3 {
            m: [
                [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
            ],
        }
    }

    /// The smallest rotation that turns the direction of `from` onto that of `to` (the
    /// identity when either is zero; a half turn about a perpendicular axis when opposite).
    pub fn rotation_between(from: Vec3, to: Vec3) -> Mat3 {
        let (lf, lt) = (from.length(), to.length());
        if lf < 1e-12 || lt < 1e-12 {
            return Mat3::IDENTITY;
        }
        let (a, b) = (from.scale(1.0 / lf), to.scale(1.0 / lt));
        let axis = a.cross(b);
        let cos = a.dot(b).clamp(-1.0, 1.0);
        if axis.length() < 1e-12 {
            if cos > 0.0 {
                return Mat3::IDENTITY;
            }
            let helper = if a.x.abs() < 0.9 { Vec3::new(1.0, 0.0, 0.0) } else { Vec3::new(0.0, 1.0, 0.0) };
            return Mat3::from_axis_angle(a.cross(helper), std::f64::consts::PI);
        }
        Mat3::from_axis_angle(axis, axis.length().atan2(cos))
    }

    /// The angle of the rotation that turns `self` into `o`, radians in [0, pi].
    pub fn angle_to(&self, o: &Mat3) -> f64 {
        let r = self.transpose() * *o;
        ((r.m[0][0] + r.m[1][1] + r.m[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }

    /// Frobenius-norm distance, used by tests.
    pub fn distance(&self, o: &Mat3) -> f64 {
        let mut s = 0.0;
        for r in 0..3 {
            for c in 0..3 {
                let d = self.m[r][c] - o.m[r][c];
                s += d * d;
            }
        }
        s.sqrt()
    }
}

impl Mul for Mat3 {
    type Output = Mat3;
    fn mul(self, o: Mat3) -> Mat3 {
        let mut m = [[0.0; 3]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.m[r][k] * o.m[k][c]).sum();
            }
        }
        Mat3 { m }
    }
}

/// Unit quaternion `w + xi + yj + zk`, used for interpolation only.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quat {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Quat {
    pub fn from_mat3(r: &Mat3) -> Quat {
        let m = &r.m;
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > 0.0 {
            let s = (tr + 1.0).sqrt() * 2.0;
            Quat { w: 0.25 * s, x: (m[2][1] - m[1][2]) / s, y: (m[0][2] - m[2][0]) / s, z: (m[1][0] - m[0][1]) / s }
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            Quat { w: (m[2][1] - m[1][2]) / s, x: 0.25 * s, y: (m[0][1] + m[1][0]) / s, z: (m[0][2] + m[2][0]) / s }
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            Quat { w: (m[0][2] - m[2][0]) / s, x: (m[0][1] + m[1][0]) / s, y: 0.25 * s, z: (m[1][2] + m[2][1]) / s }
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            Quat { w: (m[1][0] - m[0][1]) / s, x: (m[0][2] + m[2][0]) / s, y: (m[1][2] + m[2][1]) / s, z: 0.25 * s }
        };
        q.normalized()
    }

    pub fn to_mat3(self) -> Mat3 {
        let Quat { w, x, y, z } = self;
        Mat3 {
            m: [
                [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
                [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
                [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
            ],
        }
    }

    fn dot(self, o: Quat) -> f64 {
        self.w * o.w + self.x * o.x + self.y * o.y + self.z * o.z
    }

    fn normalized(self) -> Quat {
        let n = self.dot(self).sqrt();
        Quat { w: self.w / n, x: self.x / n, y: self.y / n, z: self.z / n }
    }

    /// Spherical linear interpolation along the shorter arc.
    pub fn slerp(self, o: Quat, t: f64) -> Quat {
        let mut d = self.dot(o);
        let o = if d < 0.0 {
            d = -d;
            Quat { w: -o.w, x: -o.x, y: -o.y, z: -o.z }
        } else {
            o
        };
        let (a, b) = if d > 0.9995 {
            (1.0 - t, t)
        } else {
            let th = d.acos();
            let s = th.sin();
            (((1.0 - t) * th).sin() / s, (t * th).sin() / s)
        };
        Quat { w: a * self.w + b * o.w, x: a * self.x + b * o.x, y: a * self.y + b * o.y, z: a * self.z + b * o.z }
            .normalized()
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a % two_pi;
    if r <= -std::f64::consts::PI {
        r += two_pi;
    } else if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip_all_orders() {
        let orders = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
        let angle_sets = [[0.3, -0.7, 1.2], [-2.9, 1.4, 0.1], [1.0, 0.0, -3.0]];
        for order in orders {
            for angles in angle_sets {
                let r = Mat3::from_euler(order, angles);
                let back = Mat3::from_euler(order, r.to_euler(order));
                assert!(r.distance(&back) < 1e-12, "order {order:?} angles {angles:?}");
            }
            // Gimbal lock still reproduces the matrix.
            let r = Mat3::from_euler(order, [0.4, std::f64::consts::FRAC_PI_2, -0.3]);
            let back = Mat3::from_euler(order, r.to_euler(order));
            assert!(r.distance(&back) < 1e-9, "gimbal order {order:?}");
        }
    }

    #[test]
    fn six_d_round_trip_and_noise() {
        let r = Mat3::from_euler([2, 0, 1], [0.5, -1.1, 2.0]);
        assert!(Mat3::from_6d(&r.to_6d()).distance(&r) < 1e-12);
        let noisy: Vec<f64> = r.to_6d().iter().map(|v| v * 1.3 + 0.01).collect();
        let m = Mat3::from_6d(&noisy);
        assert!((m * m.transpose()).distance(&Mat3::IDENTITY) < 1e-12);
    }

    #[test]
    fn quat_round_trip_and_slerp_endpoints() {
        let r = Mat3::from_euler([0, 1, 2], [2.5, 0.3, -2.2]);
        let q = Quat::from_mat3(&r);
        assert!(q.to_mat3().distance(&r) < 1e-12);
        let r2 = Mat3::from_euler([0, 1, 2], [-0.5, 0.1, 0.2]);
        let q2 = Quat::from_mat3(&r2);
        assert!(q.slerp(q2, 0.0).to_mat3().distance(&r) < 1e-9);
        assert!(q.slerp(q2, 1.0).to_mat3().distance(&r2) < 1e-9);
    }

    #[test]
    fn axis_angle_and_rotation_between() {
        let r = Mat3::from_axis_angle(Vec3::new(0.0, 0.0, 2.0), 0.3);
        assert!(r.distance(&Mat3::axis_rotation(2, 0.3)) < 1e-12);
        for (a, b) in [
            (Vec3::new(1.0, 0.2, -0.3), Vec3::new(-0.4, 0.9, 0.1)),
            (Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, -2.0, 0.0)),
            (Vec3::new(0.3, 0.0, 0.0), Vec3::new(5.0, 0.0, 0.0)),
        ] {
            let r = Mat3::rotation_between(a, b);
            let got = r.mul_vec(a).scale(1.0 / a.length());
            assert!(got.distance(b.scale(1.0 / b.length())) < 1e-9, "{a:?} -> {b:?}: {got:?}");
            let between = (a.dot(b) / (a.length() * b.length())).clamp(-1.0, 1.0).acos();
            assert!(
                (r.angle_to(&Mat3::IDENTITY) - between).abs() < 1e-9,
                "the smallest rotation turns by the angle between"
            );
        }
        assert!((Mat3::IDENTITY.angle_to(&Mat3::axis_rotation(1, 0.7)) - 0.7).abs() < 1e-12);
    }

    #[test]
    fn wrap_angle_range() {
        for a in [-10.0, -3.2, 0.0, 3.2, 7.0, std::f64::consts::PI] {
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
