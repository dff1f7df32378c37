//! The cable: a polyline through guide points offset from the beam axis.
//!
//! The guide point of node k is `p_k = x_k + d·(−sin θ_k, cos θ_k)`, i.e. at distance `d` on the
//! +y side of the section (the side the finger bends to when the cable is pulled). The cable runs
//! from a fixed pull point (the guide of the clamped base node) through the guides of the listed
//! nodes to the tip anchor (the last guide). Its length `L(q) = Σ |p_{k+1} − p_k|` with gradient
//! `G = ∇L` and Hessian `∇²L` enter the tension-only constraint `L(q) ≤ L₀ − δ`.

/// Cable routing: ordered guide nodes (the first must be the clamped base node) and offset.
#[derive(Debug, Clone, PartialEq)]
pub struct CablePath {
    /// Node indices of the guides, from the base pull point to the tip anchor, increasing.
    pub guides: Vec<usize>,
    /// Offset d of the guides from the beam axis (mm).
    pub offset: f64,
}

impl CablePath {
    /// Guide point of a node with dofs (x, y, θ).
    #[inline]
    pub fn guide_point(&self, q: &[f64], node: usize) -> [f64; 2] {
        let (x, y, t) = (q[3 * node], q[3 * node + 1], q[3 * node + 2]);
        [x - self.offset * t.sin(), y + self.offset * t.cos()]
    }

    /// Current length L(q) (mm).
    pub fn length(&self, q: &[f64]) -> f64 {
        self.guides
            .windows(2)
            .map(|w| {
                let (pa, pb) = (self.guide_point(q, w[0]), self.guide_point(q, w[1]));
                ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt()
            })
            .sum()
    }

    /// Largest node-index gap between consecutive guides (sets the coupling bandwidth).
    pub fn max_gap(&self) -> usize {
        self.guides
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(1)
    }

    /// Length and gradient over all dofs (`grad.len() == q.len()`, overwritten).
    pub fn length_and_gradient(&self, q: &[f64], grad: &mut [f64]) -> f64 {
        grad.iter_mut().for_each(|g| *g = 0.0);
        let mut len = 0.0;
        for w in self.guides.windows(2) {
            let (na, nb) = (w[0], w[1]);
            let (pa, pb) = (self.guide_point(q, na), self.guide_point(q, nb));
            let d = [pb[0] - pa[0], pb[1] - pa[1]];
            let l = (d[0] * d[0] + d[1] * d[1]).sqrt();
            len += l;
            if l <= 0.0 {
                continue;
            }
            let u = [d[0] / l, d[1] / l];
            self.add_point_gradient(q, na, [-u[0], -u[1]], grad);
            self.add_point_gradient(q, nb, u, grad);
        }
        len
    }

    /// Adds `gp · ∂p_node/∂q` to `grad`.
    fn add_point_gradient(&self, q: &[f64], node: usize, gp: [f64; 2], grad: &mut [f64]) {
        let t = q[3 * node + 2];
        let (s, c) = t.sin_cos();
        grad[3 * node] += gp[0];
        grad[3 * node + 1] += gp[1];
        grad[3 * node + 2] += -self.offset * (gp[0] * c + gp[1] * s);
    }

    /// Calls `add(i, j, v)` for every nonzero entry of `scale · ∇²L` with `i >= j` (global dof
    /// indices, lower triangle, each pair once).
    pub fn hessian_lower(&self, q: &[f64], scale: f64, mut add: impl FnMut(usize, usize, f64)) {
        let d = self.offset;
        for w in self.guides.windows(2) {
            let (na, nb) = (w[0], w[1]);
            let (pa, pb) = (self.guide_point(q, na), self.guide_point(q, nb));
            let dv = [pb[0] - pa[0], pb[1] - pa[1]];
            let l = (dv[0] * dv[0] + dv[1] * dv[1]).sqrt();
            if l <= 0.0 {
                continue;
            }
            let u = [dv[0] / l, dv[1] / l];
            // H = (I − u uᵀ)/l on the point coordinates; signs: +H (a,a), +H (b,b), −H (a,b).
            let h = [
                [(1.0 - u[0] * u[0]) / l, -u[0] * u[1] / l],
                [-u[0] * u[1] / l, (1.0 - u[1] * u[1]) / l],
            ];
            let jac = |node: usize| -> [[f64; 3]; 2] {
                let (s, c) = q[3 * node + 2].sin_cos();
                [[1.0, 0.0, -d * c], [0.0, 1.0, -d * s]]
            };
            let (ja, jb) = (jac(na), jac(nb));
            // JᵀHJ blocks
            let block = |jx: &[[f64; 3]; 2], jy: &[[f64; 3]; 2]| -> [[f64; 3]; 3] {
                let mut out = [[0.0; 3]; 3];
                for (p, row) in out.iter_mut().enumerate() {
                    for (r, v) in row.iter_mut().enumerate() {
                        let mut acc = 0.0;
                        for a in 0..2 {
                            for b in 0..2 {
                                acc += jx[a][p] * h[a][b] * jy[b][r];
                            }
                        }
                        *v = acc;
                    }
                }
                out
            };
            let baa = block(&ja, &ja);
            let bbb = block(&jb, &jb);
            let bba = block(&jb, &ja);
            for p in 0..3 {
                for r in 0..=p {
                    add(3 * na + p, 3 * na + r, scale * baa[p][r]);
                    add(3 * nb + p, 3 * nb + r, scale * bbb[p][r]);
                }
                for (r, v) in bba[p].iter().enumerate() {
                    add(3 * nb + p, 3 * na + r, -scale * v);
                }
            }
            // second derivative of the guide points w.r.t. θ: ∂²p/∂θ² = d (sin θ, −cos θ)
            for (node, gp) in [(na, [-u[0], -u[1]]), (nb, u)] {
                let (s, c) = q[3 * node + 2].sin_cos();
                add(
                    3 * node + 2,
                    3 * node + 2,
                    scale * d * (gp[0] * s - gp[1] * c),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let cable = CablePath {
            guides: vec![0, 1, 3, 4],
            offset: 8.0,
        };
        let q: Vec<f64> = vec![
            0.0, 0.0, 0.0, 10.0, 0.5, 0.2, 20.0, 2.0, 0.4, 29.0, 5.0, 0.7, 37.0, 10.0, 1.1,
        ];
        let n = q.len();
        let mut g = vec![0.0; n];
        cable.length_and_gradient(&q, &mut g);
        let mut hess = vec![vec![0.0; n]; n];
        cable.hessian_lower(&q, 1.0, |i, j, v| {
            hess[i][j] += v;
            if i != j {
                hess[j][i] += v;
            }
        });
        let h = 1e-6;
        for k in 0..n {
            let mut qp = q.clone();
            let mut qm = q.clone();
            qp[k] += h;
            qm[k] -= h;
            let fd = (cable.length(&qp) - cable.length(&qm)) / (2.0 * h);
            assert!((fd - g[k]).abs() < 1e-6, "grad {k}: {fd} vs {}", g[k]);
            let (mut gp, mut gm) = (vec![0.0; n], vec![0.0; n]);
            cable.length_and_gradient(&qp, &mut gp);
            cable.length_and_gradient(&qm, &mut gm);
            for p in 0..n {
                let fd = (gp[p] - gm[p]) / (2.0 * h);
                assert!(
                    (fd - hess[p][k]).abs() < 1e-5,
                    "hess {p},{k}: {fd} vs {}",
                    hess[p][k]
                );
            }
        }
    }
}
