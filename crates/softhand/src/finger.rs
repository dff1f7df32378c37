//! One finger: geometry, the FE model, its state and the backward-Euler time step.

use serde::{Deserialize, Serialize};

use crate::banded::BandMatrix;
use crate::beam::{BeamElement, SHEAR_CORRECTION};
use crate::cable::CablePath;
use crate::error::{Result, SoftHandError, invalid};
use crate::material::Material;

/// Standard gravity in mm/s².
pub const GRAVITY: f64 = 9810.0;

/// What a stretch of the finger is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SegmentKind {
    /// A compliant flexure hinge (thin spine); the cable spans it as a straight chord, so its
    /// interior nodes carry no guides.
    Hinge,
    /// A thick phalanx block; every node carries a cable guide.
    Block,
}

/// One stretch of constant rectangular section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Hinge or block.
    pub kind: SegmentKind,
    /// Length along the finger axis (mm).
    pub length: f64,
    /// Thickness in the bending plane (mm).
    pub thickness: f64,
    /// Width out of the bending plane (mm).
    pub width: f64,
    /// Number of beam elements.
    pub elements: usize,
}

/// The most beam elements one finger may have in all (the thesis' finger has 10; the mesh
/// study of docs/simulator.md refines it to 40).
pub const MAX_ELEMENTS: usize = 1000;

/// The most work one factorisation of a finger's banded step matrix may take, in
/// `dofs × half-bandwidth²` (≈ flops): 10⁹, about a second per factorisation (one per internal
/// step, more in a static solve's Newton loop). The thesis finger takes ≈ 2·10³; 1000 elements
/// whose hinges have at most 60 elements ≈ 10⁸.
pub const MAX_BAND_WORK: f64 = 1e9;

/// Finger geometry: segments from the clamped base to the tip, sampled points, cable offset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FingerGeometry {
    /// Segments from the base (arc length 0, clamped) to the tip.
    pub segments: Vec<Segment>,
    /// Arc lengths of the three sampled points in thesis order: tip, middle, base (mm). Each
    /// must coincide with a node.
    pub sampled_arc: [f64; 3],
    /// Cable guide offset from the beam axis (mm).
    pub cable_offset: f64,
}

impl Default for FingerGeometry {
    fn default() -> Self {
        Self::thesis()
    }
}

impl FingerGeometry {
    /// The calibrated thesis finger (100 mm, 15 mm wide): a hinge, then three phalanx blocks
    /// separated by two more hinges (5 mm spine, 10 mm long; blocks 15 mm thick, 20/20/30 mm
    /// long), ten elements. The sampled points are the centres of the three joints (hinges) at
    /// 5, 35 and 65 mm from the clamp — 30 mm apart, the base point close to the palm.
    pub fn thesis() -> Self {
        let hinge = Segment {
            kind: SegmentKind::Hinge,
            length: 10.0,
            thickness: 5.0,
            width: 15.0,
            elements: 2,
        };
        let block = |length: f64, elements: usize| Segment {
            kind: SegmentKind::Block,
            length,
            thickness: 15.0,
            width: 15.0,
            elements,
        };
        Self {
            segments: vec![
                hinge,
                block(20.0, 1),
                hinge,
                block(20.0, 1),
                hinge,
                block(30.0, 2),
            ],
            sampled_arc: [65.0, 35.0, 5.0],
            cable_offset: 8.0,
        }
    }

    /// A uniform beam (validation): one block segment, guides on every node; sampled points at
    /// the tip, the middle and the base end.
    pub fn uniform(
        length: f64,
        thickness: f64,
        width: f64,
        elements: usize,
        cable_offset: f64,
    ) -> Self {
        let half = if elements.is_multiple_of(2) {
            length / 2.0
        } else {
            length * ((elements / 2) as f64) / elements as f64
        };
        Self {
            segments: vec![Segment {
                kind: SegmentKind::Block,
                length,
                thickness,
                width,
                elements,
            }],
            sampled_arc: [length, half, length / elements.max(1) as f64],
            cable_offset,
        }
    }

    /// The same geometry with every segment's element count multiplied by `factor`.
    pub fn refined(&self, factor: usize) -> Self {
        let mut g = self.clone();
        for s in &mut g.segments {
            s.elements *= factor;
        }
        g
    }

    /// Total length (mm).
    pub fn length(&self) -> f64 {
        self.segments.iter().map(|s| s.length).sum()
    }

    /// Total number of elements.
    pub fn num_elements(&self) -> usize {
        self.segments.iter().map(|s| s.elements).sum()
    }

    /// Checks positivity of every dimension, that there is at least one element (and not too
    /// many), and that every sampled arc length is a node's.
    pub fn validate(&self) -> Result<()> {
        if self.segments.is_empty() {
            return Err(invalid("geometry.segments", "at least one segment", 0));
        }
        for (i, s) in self.segments.iter().enumerate() {
            for (name, v) in [
                ("length", s.length),
                ("thickness", s.thickness),
                ("width", s.width),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(invalid(
                        &format!("geometry.segments[{i}].{name}"),
                        "a positive finite value (mm)",
                        v,
                    ));
                }
            }
            if s.elements == 0 {
                return Err(invalid(
                    &format!("geometry.segments[{i}].elements"),
                    "at least 1",
                    0,
                ));
            }
        }
        // The stiffness matrix and every implicit step grow with the element count: a
        // hand-written 10^5 asked for 720 GB, 3,000 took minutes per frame.
        let total = self
            .segments
            .iter()
            .try_fold(0usize, |acc, s| acc.checked_add(s.elements));
        if total.is_none_or(|n| n > MAX_ELEMENTS) {
            return Err(invalid(
                "geometry.segments[*].elements",
                &format!("at most {MAX_ELEMENTS} elements per finger in all"),
                total.map_or("more than 2^64".to_string(), |n| n.to_string()),
            ));
        }
        // A hinge is guided only at its ends, so a long one couples all its nodes through
        // the cable: the step matrix's band fills in and the element cap alone no longer
        // bounds a step (one hinge of 900 elements made every factorisation dense, ≈ 2·10^10
        // flops, at least one per internal step). The half-bandwidth is FingerModel's.
        let max_gap = self
            .segments
            .iter()
            .filter(|s| s.kind == SegmentKind::Hinge)
            .map(|s| s.elements)
            .max()
            .unwrap_or(1)
            .max(1);
        let half_bandwidth = 5.max(3 * max_gap + 2);
        let dofs = 3 * (total.unwrap_or(0) + 1);
        let work = dofs as f64 * (half_bandwidth as f64).powi(2);
        if work > MAX_BAND_WORK {
            return Err(invalid(
                "geometry.segments[*].elements",
                &format!(
                    "a banded step of at most {MAX_BAND_WORK:e} flops per factorisation \
                     (dofs × half-bandwidth²; a hinge's nodes are guided only at its ends): \
                     fewer elements per hinge"
                ),
                format!("{dofs} dofs × {half_bandwidth}² = {work:.2e}"),
            ));
        }
        if !(self.cable_offset.is_finite() && self.cable_offset > 0.0) {
            return Err(invalid(
                "geometry.cable_offset",
                "a positive finite offset (mm)",
                self.cable_offset,
            ));
        }
        // Each sampled point must be a node (checked here, with the rest, rather than when
        // the first sample is simulated).
        let arcs = self.node_arcs();
        let tol = 1e-9 * self.length();
        for (k, s) in self.sampled_arc.iter().enumerate() {
            if !arcs.iter().any(|x| (x - s).abs() <= tol) {
                return Err(invalid(
                    &format!("geometry.sampled_arc[{k}]"),
                    "the arc length of a node",
                    s,
                ));
            }
        }
        Ok(())
    }

    /// Arc lengths of the nodes from the clamp (mm), as [`FingerModel::new`] places them.
    fn node_arcs(&self) -> Vec<f64> {
        let mut arcs = vec![0.0];
        let mut s0 = 0.0;
        for seg in &self.segments {
            let le = seg.length / seg.elements as f64;
            arcs.extend((0..seg.elements).map(|k| s0 + le * (k + 1) as f64));
            s0 += seg.length;
        }
        arcs
    }
}

/// Physical and numerical parameters of a finger simulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FingerParams {
    /// Material.
    pub material: Material,
    /// Timoshenko shear flexibility (false: Euler–Bernoulli, Φ = 0).
    pub timoshenko: bool,
    /// Stiffness-proportional (corotational) damping coefficient β_R (s).
    pub damping_stiffness: f64,
    /// Mass-proportional damping coefficient α_R (1/s).
    pub damping_mass: f64,
    /// Gravity along the finger axis, from base to tip (mm/s²); the hand hangs, so + is down.
    pub gravity: f64,
    /// Internal time step h (s).
    pub dt: f64,
}

impl Default for FingerParams {
    fn default() -> Self {
        Self {
            material: Material::new(500.0, 0.45),
            timoshenko: true,
            damping_stiffness: 0.01,
            damping_mass: 0.0,
            gravity: GRAVITY,
            dt: 0.005,
        }
    }
}

impl FingerParams {
    /// Checks the ranges of all parameters.
    pub fn validate(&self) -> Result<()> {
        self.material.validate()?;
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.005 + 1e-15) {
            return Err(invalid("params.dt", "0 < dt <= 0.005 s", self.dt));
        }
        for (name, v) in [
            ("damping_stiffness", self.damping_stiffness),
            ("damping_mass", self.damping_mass),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(
                    &format!("params.{name}"),
                    "a non-negative finite value",
                    v,
                ));
            }
        }
        if !self.gravity.is_finite() {
            return Err(invalid("params.gravity", "a finite value", self.gravity));
        }
        Ok(())
    }
}

/// The assembled FE model of one finger (node 0 is clamped).
#[derive(Debug, Clone, PartialEq)]
pub struct FingerModel {
    /// Parameters it was built with.
    pub params: FingerParams,
    /// Reference node positions along the axis (arc length, mm); the rest shape is straight.
    pub rest_arc: Vec<f64>,
    /// Elements.
    pub elements: Vec<BeamElement>,
    /// Lumped translational mass per node (kg).
    pub mass: Vec<f64>,
    /// Lumped rotational inertia per node (kg·mm²).
    pub inertia: Vec<f64>,
    /// Cable routing.
    pub cable: CablePath,
    /// Node indices of the sampled points (tip, middle, base).
    pub sampled: [usize; 3],
    /// Half-bandwidth of the free-dof system.
    pub half_bandwidth: usize,
}

/// Dynamic state of a finger: dofs (x, y, θ) per node, including the clamped node 0.
#[derive(Debug, Clone, PartialEq)]
pub struct FingerState {
    /// Generalised coordinates, 3 per node.
    pub q: Vec<f64>,
    /// Generalised velocities, 3 per node.
    pub v: Vec<f64>,
    /// Cable tension of the last step (mN), ≥ 0.
    pub tension: f64,
}

/// How the cable is driven during a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Actuation {
    /// No cable force.
    Free,
    /// Displacement mode: cable length ≤ rest length − δ (mm), tension-only.
    Displacement(f64),
    /// Force mode: prescribed tension (mN, finite and ≥ 0: a cable cannot push).
    Force(f64),
}

/// Loads for a static solve.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StaticLoad {
    /// Include gravity.
    pub gravity: bool,
    /// Dead point loads: (node, [fx, fy, moment]) in mN and mN·mm.
    pub point_loads: Vec<(usize, [f64; 3])>,
    /// Prescribed cable tension (mN, finite and ≥ 0), force mode.
    pub tension: f64,
}

impl FingerModel {
    /// Builds the model; fails on invalid geometry or parameters, or when a sampled arc length
    /// is not a node.
    pub fn new(geometry: &FingerGeometry, params: FingerParams) -> Result<Self> {
        geometry.validate()?;
        params.validate()?;
        let mat = params.material;
        let g_mod = mat.shear_modulus();
        let mut rest_arc = vec![0.0];
        let mut guided = vec![true];
        let mut elements = Vec::new();
        let mut mass = vec![0.0];
        let mut inertia = vec![0.0];
        let mut s0 = 0.0;
        for seg in &geometry.segments {
            let le = seg.length / seg.elements as f64;
            let area = seg.width * seg.thickness;
            let second = seg.width * seg.thickness.powi(3) / 12.0;
            let ei = mat.young_kpa * second;
            let phi = if params.timoshenko {
                12.0 * ei / (SHEAR_CORRECTION * g_mod * area * le * le)
            } else {
                0.0
            };
            let me = mat.density * area * le;
            let je = mat.density * le * (second + area * le * le / 12.0);
            // the first node of a block is a guide too (the cable enters the block there)
            if seg.kind == SegmentKind::Block
                && let Some(last) = guided.last_mut()
            {
                *last = true;
            }
            for k in 0..seg.elements {
                let a = rest_arc.len() - 1;
                let s = s0 + le * (k + 1) as f64;
                rest_arc.push(s);
                let is_end = k + 1 == seg.elements;
                guided.push(seg.kind == SegmentKind::Block || is_end);
                mass[a] += me / 2.0;
                inertia[a] += je / 2.0;
                mass.push(me / 2.0);
                inertia.push(je / 2.0);
                elements.push(BeamElement {
                    a,
                    b: a + 1,
                    l0: le,
                    beta0: 0.0,
                    ea: mat.young_kpa * area,
                    ei,
                    phi,
                });
            }
            s0 += seg.length;
        }
        let guides: Vec<usize> = guided
            .iter()
            .enumerate()
            .filter(|(_, g)| **g)
            .map(|(i, _)| i)
            .collect();
        let cable = CablePath {
            guides,
            offset: geometry.cable_offset,
        };
        let tol = 1e-9 * geometry.length();
        let mut sampled = [0; 3];
        for (k, s) in geometry.sampled_arc.iter().enumerate() {
            sampled[k] = rest_arc
                .iter()
                .position(|x| (x - s).abs() <= tol)
                .ok_or_else(|| {
                    invalid(
                        &format!("geometry.sampled_arc[{k}]"),
                        "the arc length of a node",
                        s,
                    )
                })?;
        }
        let half_bandwidth = 5.max(3 * cable.max_gap() + 2);
        Ok(Self {
            params,
            rest_arc,
            elements,
            mass,
            inertia,
            cable,
            sampled,
            half_bandwidth,
        })
    }

    /// Number of nodes (including the clamped base).
    pub fn num_nodes(&self) -> usize {
        self.rest_arc.len()
    }

    /// Number of free dofs.
    pub fn num_free(&self) -> usize {
        3 * (self.num_nodes() - 1)
    }

    /// The straight, undeformed state at rest.
    pub fn rest_state(&self) -> FingerState {
        let n = self.num_nodes();
        let mut q = vec![0.0; 3 * n];
        for (i, s) in self.rest_arc.iter().enumerate() {
            q[3 * i] = *s;
        }
        FingerState {
            q,
            v: vec![0.0; 3 * n],
            tension: 0.0,
        }
    }

    /// Position (x along the axis, y towards the cable side) of node `i`.
    pub fn node_position(&self, state: &FingerState, i: usize) -> [f64; 2] {
        [state.q[3 * i], state.q[3 * i + 1]]
    }

    /// Positions of the sampled points (tip, middle, base).
    pub fn sampled_positions(&self, state: &FingerState) -> [[f64; 2]; 3] {
        self.sampled.map(|i| self.node_position(state, i))
    }

    /// Cable length at a state (mm).
    pub fn cable_length(&self, state: &FingerState) -> f64 {
        self.cable.length(&state.q)
    }

    /// Internal (elastic) force on every dof and the strain energy.
    pub fn internal_force(&self, q: &[f64], f: &mut [f64]) -> f64 {
        f.iter_mut().for_each(|x| *x = 0.0);
        let mut energy = 0.0;
        for e in &self.elements {
            let st = e.evaluate(node(q, e.a), node(q, e.b));
            energy += e.energy(&st);
            for k in 0..3 {
                f[3 * e.a + k] += st.force[k];
                f[3 * e.b + k] += st.force[3 + k];
            }
        }
        energy
    }

    /// Corotational damping force β_R Bᵀ k_l B v on every dof.
    pub fn damping_force(&self, q: &[f64], v: &[f64], f: &mut [f64]) {
        f.iter_mut().for_each(|x| *x = 0.0);
        let beta = self.params.damping_stiffness;
        for e in &self.elements {
            let st = e.evaluate(node(q, e.a), node(q, e.b));
            let rates = st.local_rates(node(v, e.a), node(v, e.b));
            let mut sig = [0.0; 3];
            for (i, s) in sig.iter_mut().enumerate() {
                *s = beta * (0..3).map(|j| st.kl[i][j] * rates[j]).sum::<f64>();
            }
            for k in 0..6 {
                let fk = st.b[0][k] * sig[0] + st.b[1][k] * sig[1] + st.b[2][k] * sig[2];
                let nd = if k < 3 { e.a } else { e.b };
                f[3 * nd + k % 3] += fk;
            }
        }
    }

    /// Total mechanical energy: kinetic + strain + gravitational potential (mN·mm).
    pub fn energy(&self, state: &FingerState) -> f64 {
        let mut f = vec![0.0; state.q.len()];
        let strain = self.internal_force(&state.q, &mut f);
        let mut kin = 0.0;
        let mut pot = 0.0;
        for i in 0..self.num_nodes() {
            kin += 0.5 * self.mass[i] * (state.v[3 * i].powi(2) + state.v[3 * i + 1].powi(2));
            kin += 0.5 * self.inertia[i] * state.v[3 * i + 2].powi(2);
            pot -= self.mass[i] * self.params.gravity * state.q[3 * i];
        }
        kin + strain + pot
    }

    /// Solves the static equilibrium under `load` by Newton's method with `load_steps`
    /// increments, starting from `state` (velocities are zeroed).
    pub fn solve_static(
        &self,
        state: &mut FingerState,
        load: &StaticLoad,
        load_steps: usize,
    ) -> Result<()> {
        if !(load.tension.is_finite() && load.tension >= 0.0) {
            return Err(invalid(
                "load.tension",
                "a finite tension ≥ 0 mN (a cable cannot push)",
                load.tension,
            ));
        }
        let nf = self.num_free();
        let n = self.num_nodes();
        let mut f = vec![0.0; 3 * n];
        let mut grad = vec![0.0; 3 * n];
        let steps = load_steps.max(1);
        for step in 1..=steps {
            let lam = step as f64 / steps as f64;
            let mut converged = false;
            let mut res_norm = f64::INFINITY;
            for _iter in 0..60 {
                let mut a = BandMatrix::zeros(nf, self.half_bandwidth);
                self.internal_force(&state.q, &mut f);
                self.assemble_tangent(&state.q, &mut a, 1.0, 0.0, true);
                let tension = lam * load.tension;
                if tension != 0.0 {
                    self.cable.length_and_gradient(&state.q, &mut grad);
                    add_cable_hessian(&self.cable, &state.q, tension, &mut a);
                }
                let mut rhs = vec![0.0; nf];
                let mut scale = 0.0f64;
                for i in 1..n {
                    let gload = if load.gravity {
                        lam * self.mass[i] * self.params.gravity
                    } else {
                        0.0
                    };
                    for k in 0..3 {
                        let ext = if k == 0 { gload } else { 0.0 };
                        let cab = if tension != 0.0 {
                            tension * grad[3 * i + k]
                        } else {
                            0.0
                        };
                        rhs[3 * (i - 1) + k] = ext - f[3 * i + k] - cab;
                        scale = scale.max(f[3 * i + k].abs()).max(ext.abs()).max(cab.abs());
                    }
                }
                for (nd, p) in &load.point_loads {
                    if *nd == 0 || *nd >= n {
                        return Err(invalid("load.point_loads.node", "a free node index", nd));
                    }
                    for k in 0..3 {
                        rhs[3 * (nd - 1) + k] += lam * p[k];
                        scale = scale.max((lam * p[k]).abs());
                    }
                }
                res_norm = rhs.iter().map(|x| x * x).sum::<f64>().sqrt();
                if res_norm <= 1e-10 * scale.max(1e-30) || res_norm < 1e-13 {
                    converged = true;
                    break;
                }
                let chol = match a.clone().cholesky_in_place() {
                    Ok(c) => c,
                    Err(_) => {
                        let mut a2 = BandMatrix::zeros(nf, self.half_bandwidth);
                        self.assemble_tangent(&state.q, &mut a2, 1.0, 0.0, false);
                        a2.cholesky_in_place()?
                    }
                };
                chol.solve_in_place(&mut rhs);
                let mut max_dq = 0.0f64;
                for (i, d) in rhs.iter().enumerate() {
                    state.q[3 + i] += d;
                    max_dq = max_dq.max(d.abs());
                }
                if state.q.iter().any(|x| !x.is_finite()) {
                    return Err(SoftHandError::Diverged { step });
                }
                if max_dq < 1e-11 {
                    converged = true;
                    break;
                }
            }
            if !converged {
                return Err(SoftHandError::NoConvergence {
                    iterations: 60,
                    residual: res_norm,
                });
            }
        }
        state.v.iter_mut().for_each(|x| *x = 0.0);
        state.tension = load.tension;
        Ok(())
    }

    /// Adds `k_scale·(K_material [+ K_geometric]) + (β_R/h)·K_material` into `a` (free dofs).
    fn assemble_tangent(
        &self,
        q: &[f64],
        a: &mut BandMatrix,
        k_scale: f64,
        damp_over_h: f64,
        geometric: bool,
    ) {
        let km_scale = k_scale + damp_over_h;
        for e in &self.elements {
            let st = e.evaluate(node(q, e.a), node(q, e.b));
            let km = st.material_tangent();
            let kg = if geometric {
                Some(st.geometric_tangent())
            } else {
                None
            };
            for p in 0..6 {
                let gp = 3 * if p < 3 { e.a } else { e.b } + p % 3;
                if gp < 3 {
                    continue;
                }
                for r in 0..6 {
                    let gr = 3 * if r < 3 { e.a } else { e.b } + r % 3;
                    if gr < 3 || gr > gp {
                        continue;
                    }
                    let mut v = km_scale * km[p][r];
                    if let Some(kg) = &kg {
                        v += k_scale * kg[p][r];
                    }
                    a.add_lower(gp - 3, gr - 3, v);
                }
            }
        }
    }
}

#[inline]
fn node(q: &[f64], i: usize) -> [f64; 3] {
    [q[3 * i], q[3 * i + 1], q[3 * i + 2]]
}

fn add_cable_hessian(cable: &CablePath, q: &[f64], tension: f64, a: &mut BandMatrix) {
    cable.hessian_lower(q, tension, |i, j, v| {
        if i >= 3 && j >= 3 {
            a.add_lower(i - 3, j - 3, v);
        }
    });
}

/// Reusable buffers and the time stepper of one finger.
#[derive(Debug, Clone)]
pub struct Stepper {
    a: BandMatrix,
    rhs: Vec<f64>,
    force: Vec<f64>,
    grad: Vec<f64>,
    b: Vec<f64>,
    /// Cable rest length L₀ (mm) used in displacement mode.
    pub rest_length: f64,
    /// Number of factorisations that needed the fallback without geometric terms.
    pub fallbacks: usize,
    steps: usize,
}

impl Stepper {
    /// A stepper for `model` whose cable rest length is the cable length at `reference`.
    pub fn new(model: &FingerModel, reference: &FingerState) -> Self {
        let n = 3 * model.num_nodes();
        Self {
            a: BandMatrix::zeros(model.num_free(), model.half_bandwidth),
            rhs: vec![0.0; model.num_free()],
            force: vec![0.0; n],
            grad: vec![0.0; n],
            b: vec![0.0; model.num_free()],
            rest_length: model.cable_length(reference),
            fallbacks: 0,
            steps: 0,
        }
    }

    /// Fills `self.a` with the system matrix and `self.force` with the internal force.
    fn assemble(&mut self, model: &FingerModel, q: &[f64], geometric: bool) {
        let p = &model.params;
        let inv_h = 1.0 / p.dt;
        let mass_coef = inv_h * inv_h + p.damping_mass * inv_h;
        let km_scale = 1.0 + p.damping_stiffness * inv_h;
        let a = &mut self.a;
        a.clear();
        self.force.iter_mut().for_each(|x| *x = 0.0);
        for i in 1..model.num_nodes() {
            let d = 3 * (i - 1);
            a.add_lower(d, d, model.mass[i] * mass_coef);
            a.add_lower(d + 1, d + 1, model.mass[i] * mass_coef);
            a.add_lower(d + 2, d + 2, model.inertia[i] * mass_coef);
        }
        for e in &model.elements {
            let st = e.evaluate(node(q, e.a), node(q, e.b));
            for k in 0..3 {
                self.force[3 * e.a + k] += st.force[k];
                self.force[3 * e.b + k] += st.force[3 + k];
            }
            let km = st.material_tangent();
            let kg = if geometric {
                st.geometric_tangent()
            } else {
                [[0.0; 6]; 6]
            };
            for pp in 0..6 {
                let gp = 3 * if pp < 3 { e.a } else { e.b } + pp % 3;
                if gp < 3 {
                    continue;
                }
                for r in 0..6 {
                    let gr = 3 * if r < 3 { e.a } else { e.b } + r % 3;
                    if gr < 3 || gr > gp {
                        continue;
                    }
                    a.add_lower(gp - 3, gr - 3, km_scale * km[pp][r] + kg[pp][r]);
                }
            }
        }
    }

    /// One backward-Euler step of length h with one linearised solve:
    /// `[M(1/h² + α/h) + K + (β/h)K_m + T∇²L] Δq = M v/h + f_ext − f_int(q) − T Gᵀ`,
    /// with the tension from the tension-only constraint in displacement mode. If the matrix is
    /// not positive definite, the step is retried without the geometric terms (counted in
    /// [`Stepper::fallbacks`]); if that fails too, the error is returned.
    pub fn step(
        &mut self,
        model: &FingerModel,
        state: &mut FingerState,
        act: Actuation,
    ) -> Result<()> {
        if let Actuation::Force(t) = act
            && !(t.is_finite() && t >= 0.0)
        {
            return Err(invalid(
                "actuation",
                "a finite tension ≥ 0 mN (a cable cannot push)",
                t,
            ));
        }
        let p = &model.params;
        let inv_h = 1.0 / p.dt;
        let n = model.num_nodes();
        self.steps += 1;
        let cable_on = !matches!(act, Actuation::Free);
        let length = if cable_on {
            model.cable.length_and_gradient(&state.q, &mut self.grad)
        } else {
            0.0
        };
        let hess_t = match act {
            Actuation::Free => 0.0,
            Actuation::Displacement(_) => state.tension,
            Actuation::Force(t) => t,
        };
        self.assemble(model, &state.q, true);
        if hess_t > 0.0 {
            add_cable_hessian(&model.cable, &state.q, hess_t, &mut self.a);
        }
        if self.a.factor_in_place().is_err() {
            self.fallbacks += 1;
            self.assemble(model, &state.q, false);
            self.a.factor_in_place()?;
        }
        for i in 1..n {
            for k in 0..3 {
                let m = if k < 2 {
                    model.mass[i]
                } else {
                    model.inertia[i]
                };
                let ext = if k == 0 {
                    model.mass[i] * p.gravity
                } else {
                    0.0
                };
                self.rhs[3 * (i - 1) + k] =
                    m * state.v[3 * i + k] * inv_h + ext - self.force[3 * i + k];
            }
        }
        if let Actuation::Force(t) = act {
            for (r, g) in self.rhs.iter_mut().zip(&self.grad[3..]) {
                *r -= t * g;
            }
        }
        self.a.solve_factored(&mut self.rhs);
        let mut tension = 0.0;
        match act {
            Actuation::Free => {}
            Actuation::Force(t) => tension = t,
            Actuation::Displacement(delta) => {
                self.b.copy_from_slice(&self.grad[3..]);
                self.a.solve_factored(&mut self.b);
                let g_free = length - (self.rest_length - delta)
                    + self.grad[3..]
                        .iter()
                        .zip(&self.rhs)
                        .map(|(g, a)| g * a)
                        .sum::<f64>();
                let gb: f64 = self.grad[3..].iter().zip(&self.b).map(|(g, b)| g * b).sum();
                if g_free > 0.0 && gb > 0.0 {
                    tension = g_free / gb;
                    for (r, b) in self.rhs.iter_mut().zip(&self.b) {
                        *r -= tension * b;
                    }
                }
            }
        }
        for (i, d) in self.rhs.iter().enumerate() {
            state.q[3 + i] += d;
            state.v[3 + i] = d * inv_h;
        }
        state.tension = tension;
        if !(tension.is_finite() && state.q.iter().all(|x| x.is_finite())) {
            return Err(SoftHandError::Diverged { step: self.steps });
        }
        Ok(())
    }
}
