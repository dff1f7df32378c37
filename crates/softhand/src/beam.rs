//! The planar co-rotational Timoshenko beam element (Crisfield's formulation).
//!
//! Nodes a and b carry dofs (x, y, θ). With the current chord length l, chord angle β and the
//! reference chord angle β₀, the local deformations are the axial stretch u = l − L₀ and the end
//! rotations relative to the rotated chord θ̄ᵢ = wrap(θᵢ − (β − β₀)). Local forces are
//! N = EA/L₀·u and `[M₁, M₂] = EI/(L₀(1+Φ))·[[4+Φ, 2−Φ], [2−Φ, 4+Φ]]·[θ̄₁, θ̄₂]` with the shear
//! parameter Φ = 12EI/(κGA L₀²). With r = [−c, −s, 0, c, s, 0], z = [s, −c, 0, −s, c, 0] and
//! B = [r; e₃ − z/l; e₆ − z/l], the global force is f = Bᵀ[N, M₁, M₂] and the consistent tangent
//! is K = Bᵀ k_l B + (N/l) z zᵀ + ((M₁+M₂)/l²)(r zᵀ + z rᵀ).

use std::f64::consts::PI;

/// Timoshenko shear correction factor of a rectangular section.
pub const SHEAR_CORRECTION: f64 = 5.0 / 6.0;

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    let mut x = a.rem_euclid(2.0 * PI);
    if x > PI {
        x -= 2.0 * PI;
    }
    x
}

/// Section and reference data of one element.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamElement {
    /// Index of the first node.
    pub a: usize,
    /// Index of the second node.
    pub b: usize,
    /// Reference length L₀ (mm).
    pub l0: f64,
    /// Reference chord angle β₀ (rad).
    pub beta0: f64,
    /// Axial stiffness EA (mN).
    pub ea: f64,
    /// Bending stiffness EI (mN·mm²).
    pub ei: f64,
    /// Shear parameter Φ = 12EI/(κGA L₀²); zero gives Euler–Bernoulli.
    pub phi: f64,
}

/// Everything one element contributes at a given configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElementState {
    /// Local deformations [u, θ̄₁, θ̄₂].
    pub local: [f64; 3],
    /// Local forces [N, M₁, M₂].
    pub stress: [f64; 3],
    /// Global internal force on the six dofs (xa, ya, θa, xb, yb, θb).
    pub force: [f64; 6],
    /// B matrix rows (the gradient of the local deformations).
    pub b: [[f64; 6]; 3],
    /// Local stiffness k_l (3 × 3, symmetric).
    pub kl: [[f64; 3]; 3],
    /// Current chord length l.
    pub length: f64,
    /// r vector.
    pub r: [f64; 6],
    /// z vector.
    pub z: [f64; 6],
}

impl BeamElement {
    /// Local stiffness matrix k_l = diag(EA/L₀, bending block).
    pub fn local_stiffness(&self) -> [[f64; 3]; 3] {
        let kb = self.ei / (self.l0 * (1.0 + self.phi));
        let p = self.phi;
        [
            [self.ea / self.l0, 0.0, 0.0],
            [0.0, kb * (4.0 + p), kb * (2.0 - p)],
            [0.0, kb * (2.0 - p), kb * (4.0 + p)],
        ]
    }

    /// Evaluates the element at the nodal dofs `qa = (x, y, θ)` and `qb`.
    pub fn evaluate(&self, qa: [f64; 3], qb: [f64; 3]) -> ElementState {
        let dx = qb[0] - qa[0];
        let dy = qb[1] - qa[1];
        let l = (dx * dx + dy * dy).sqrt();
        let c = dx / l;
        let s = dy / l;
        let beta = dy.atan2(dx);
        let rot = beta - self.beta0;
        let u = l - self.l0;
        let t1 = wrap_angle(qa[2] - rot);
        let t2 = wrap_angle(qb[2] - rot);
        let kl = self.local_stiffness();
        let n = kl[0][0] * u;
        let m1 = kl[1][1] * t1 + kl[1][2] * t2;
        let m2 = kl[2][1] * t1 + kl[2][2] * t2;
        let r = [-c, -s, 0.0, c, s, 0.0];
        let z = [s, -c, 0.0, -s, c, 0.0];
        let mut b1 = [0.0; 6];
        let mut b2 = [0.0; 6];
        for k in 0..6 {
            b1[k] = -z[k] / l;
            b2[k] = -z[k] / l;
        }
        b1[2] += 1.0;
        b2[5] += 1.0;
        let mut force = [0.0; 6];
        for k in 0..6 {
            force[k] = r[k] * n + b1[k] * m1 + b2[k] * m2;
        }
        ElementState {
            local: [u, t1, t2],
            stress: [n, m1, m2],
            force,
            b: [r, b1, b2],
            kl,
            length: l,
            r,
            z,
        }
    }

    /// Strain energy ½ N u + ½ θ̄ᵀ k_b θ̄ (mN·mm = µJ).
    pub fn energy(&self, st: &ElementState) -> f64 {
        0.5 * (st.stress[0] * st.local[0] + st.stress[1] * st.local[1] + st.stress[2] * st.local[2])
    }
}

impl ElementState {
    /// Material tangent Bᵀ k_l B (6 × 6), used for stiffness and stiffness-proportional damping.
    pub fn material_tangent(&self) -> [[f64; 6]; 6] {
        let mut kb = [[0.0; 6]; 3]; // k_l B
        for (i, row) in kb.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = self.kl[i][0] * self.b[0][k]
                    + self.kl[i][1] * self.b[1][k]
                    + self.kl[i][2] * self.b[2][k];
            }
        }
        let mut out = [[0.0; 6]; 6];
        for (p, row) in out.iter_mut().enumerate() {
            for (q, v) in row.iter_mut().enumerate() {
                *v = self.b[0][p] * kb[0][q] + self.b[1][p] * kb[1][q] + self.b[2][p] * kb[2][q];
            }
        }
        out
    }

    /// Geometric tangent (N/l) z zᵀ + ((M₁+M₂)/l²)(r zᵀ + z rᵀ).
    pub fn geometric_tangent(&self) -> [[f64; 6]; 6] {
        let l = self.length;
        let a = self.stress[0] / l;
        let m = (self.stress[1] + self.stress[2]) / (l * l);
        let mut out = [[0.0; 6]; 6];
        for (p, row) in out.iter_mut().enumerate() {
            for (q, v) in row.iter_mut().enumerate() {
                *v =
                    a * self.z[p] * self.z[q] + m * (self.r[p] * self.z[q] + self.z[p] * self.r[q]);
            }
        }
        out
    }

    /// Rates of the local deformations B·v for nodal velocities `va`, `vb`.
    pub fn local_rates(&self, va: [f64; 3], vb: [f64; 3]) -> [f64; 3] {
        let v = [va[0], va[1], va[2], vb[0], vb[1], vb[2]];
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            *o = (0..6).map(|k| self.b[i][k] * v[k]).sum();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn elem() -> BeamElement {
        BeamElement {
            a: 0,
            b: 1,
            l0: 10.0,
            beta0: 0.0,
            ea: 3000.0,
            ei: 900.0,
            phi: 0.2,
        }
    }

    /// The analytic force is the gradient of the energy and the tangent is the force's Jacobian.
    #[test]
    fn force_and_tangent_match_finite_differences() {
        let e = elem();
        let qa = [0.3, -0.2, 0.15];
        let qb = [9.5, 2.0, -0.4];
        let st = e.evaluate(qa, qb);
        let q = [qa[0], qa[1], qa[2], qb[0], qb[1], qb[2]];
        let eval = |q: &[f64; 6]| e.evaluate([q[0], q[1], q[2]], [q[3], q[4], q[5]]);
        let h = 1e-6;
        let km = st.material_tangent();
        let kg = st.geometric_tangent();
        for k in 0..6 {
            let mut qp = q;
            let mut qm = q;
            qp[k] += h;
            qm[k] -= h;
            let (sp, sm) = (eval(&qp), eval(&qm));
            let de = (e.energy(&sp) - e.energy(&sm)) / (2.0 * h);
            assert!(
                (de - st.force[k]).abs() < 1e-5 * (1.0 + st.force[k].abs()),
                "dof {k}: {de} vs {}",
                st.force[k]
            );
            for p in 0..6 {
                let df = (sp.force[p] - sm.force[p]) / (2.0 * h);
                let kk = km[p][k] + kg[p][k];
                assert!(
                    (df - kk).abs() < 1e-4 * (1.0 + kk.abs()),
                    "K[{p}][{k}]: {df} vs {kk}"
                );
            }
        }
    }

    #[test]
    fn wrap_is_in_range() {
        for a in [-10.0, -PI, -1.0, 0.0, 1.0, PI, 7.0, 100.0] {
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-15 && w <= PI + 1e-15);
            assert!(
                ((a - w) / (2.0 * PI)).fract().abs() < 1e-9
                    || ((a - w) / (2.0 * PI)).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
