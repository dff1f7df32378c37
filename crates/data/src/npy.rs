//! NumPy `.npy` import and export in the NRI / SMG layout.
//!
//! A split is three files in one directory, named `loc_{split}{suffix}.npy`,
//! `vel_{split}{suffix}.npy` and `edges_{split}{suffix}.npy` (NRI: `loc_train_springs5.npy`;
//! SMG: `loc_train_softtt.npy`):
//!
//! | file | shape | dtype | meaning |
//! |---|---|---|---|
//! | `loc_…` | `[S, T, D, N]` | float64 or float32 | positions (D = 2 springs, 3 soft hand) |
//! | `vel_…` | `[S, T, D', N]` | float64 or float32 | velocities (NRI) **or** actions copied on every node (SMG) |
//! | `edges_…` | `[S, N, N]` | any int or float holding 0..=255 | ground-truth edge types, optional |
//!
//! Note the axis order: the feature axis comes *before* the node axis, unlike [`Dataset`]'s
//! `[S, T, N, Ds]`. On import the caller says what `vel` holds ([`VelMeaning`]); with
//! `infer_mask`, a node whose positions are exactly zero in every frame is marked absent (the
//! SMG convention for zero-padded fingers). Values are stored as `f32` in the data set.

use std::fs;
use std::path::{Path, PathBuf};

use npyz::{DType, TypeChar, WriterBuilder};

use crate::dataset::{Dataset, DatasetParts, Dims, Quantity};
use crate::error::{DataError, Result};
use crate::native::write_atomic;

/// What the `vel_…` file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelMeaning {
    /// Velocities: appended to the predicted state (NRI springs: state = x, y, vx, vy).
    Velocities,
    /// Actions copied on every node (SMG soft hand: 4 cable commands); taken from the first
    /// present node and checked to be identical on every present node.
    Actions,
    /// Do not read a `vel_…` file.
    Ignore,
}

/// Options of [`import_npy`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyImport {
    /// What `vel_…` holds.
    pub vel: VelMeaning,
    /// Mark nodes whose positions are exactly 0 in every frame as absent.
    pub infer_mask: bool,
    /// Unit of the positions (`mm` for the soft hand; empty for springs).
    pub position_unit: String,
}

impl Default for NpyImport {
    fn default() -> Self {
        Self {
            vel: VelMeaning::Velocities,
            infer_mask: true,
            position_unit: String::new(),
        }
    }
}

/// What to write as `vel_…` on export.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelExport {
    /// Actions if the data set has them; otherwise the state dims after the first quantity if
    /// there is more than one quantity; otherwise no `vel` file.
    Auto,
    /// The actions, copied on every present node (zeros on absent nodes).
    Actions,
    /// `loc` = state dims `0..k`, `vel` = state dims `k..Ds`.
    StateAfter(usize),
    /// No `vel` file; `loc` = the whole state.
    None,
}

/// Float type of exported `loc`/`vel` files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NpyFloat {
    /// float32 (`<f4`).
    F32,
    /// float64 (`<f8`), as NRI and SMG write.
    F64,
}

/// Options of [`export_npy`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NpyExport {
    /// What to write as `vel_…`.
    pub vel: VelExport,
    /// Float type of `loc`/`vel`.
    pub float: NpyFloat,
}

impl Default for NpyExport {
    fn default() -> Self {
        Self {
            vel: VelExport::Auto,
            float: NpyFloat::F64,
        }
    }
}

/// The three file paths of a split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyPaths {
    /// `loc_{split}{suffix}.npy`.
    pub loc: PathBuf,
    /// `vel_{split}{suffix}.npy`.
    pub vel: PathBuf,
    /// `edges_{split}{suffix}.npy`.
    pub edges: PathBuf,
}

impl NpyPaths {
    /// The paths of `split` (e.g. `train`) with `suffix` (e.g. `_springs5`) in `dir`.
    pub fn new(dir: &Path, split: &str, suffix: &str) -> Self {
        let f = |kind: &str| dir.join(format!("{kind}_{split}{suffix}.npy"));
        Self {
            loc: f("loc"),
            vel: f("vel"),
            edges: f("edges"),
        }
    }
}

/// A `.npy` array read as `f64` values in C order.
struct Array {
    shape: Vec<u64>,
    data: Vec<f64>,
}

fn npy_err(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Npy {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// The `shape` tuple of a `.npy` header, read without interpreting anything else: `Ok(None)` if
/// the bytes are not a `.npy` file or the shape is not a tuple or list of plain integers (the
/// full parser reports those); an error for a header that declares more bytes than the file
/// has (npyz would allocate that many first: up to 4 GiB) or names `shape` more than once
/// (npyz keeps the last, so a first one could pass this check while the one used did not).
fn header_shape(bytes: &[u8]) -> std::result::Result<Option<Vec<u64>>, String> {
    let Some(rest) = bytes.strip_prefix(b"\x93NUMPY") else {
        return Ok(None);
    };
    let Some((&major, rest)) = rest.split_first() else {
        return Ok(None);
    };
    let Some(rest) = rest.get(1..) else {
        return Ok(None); // minor version
    };
    let split = if major == 1 {
        rest.split_at_checked(2)
            .map(|(l, rest)| (u16::from_le_bytes([l[0], l[1]]) as usize, rest))
    } else {
        rest.split_at_checked(4)
            .map(|(l, rest)| (u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize, rest))
    };
    let Some((len, rest)) = split else {
        return Ok(None);
    };
    let Some(header) = rest.get(..len) else {
        return Err(format!(
            "the header declares {len} bytes, but only {} follow",
            rest.len()
        ));
    };
    let mut keys = [&b"'shape'"[..], b"\"shape\""].into_iter().flat_map(|k| {
        header
            .windows(k.len())
            .enumerate()
            .filter(move |(_, w)| *w == k)
            .map(move |(at, _)| at + k.len())
    });
    let Some(key) = keys.next() else {
        return Ok(None);
    };
    if keys.next().is_some() {
        return Err("the header names 'shape' more than once".into());
    }
    let mut it = header[key..].iter().skip_while(|b| b.is_ascii_whitespace());
    if it.next() != Some(&b':') {
        return Ok(None);
    }
    let mut it = it.skip_while(|b| b.is_ascii_whitespace());
    let close = match it.next() {
        Some(b'(') => b')',
        Some(b'[') => b']',
        _ => return Ok(None),
    };
    let inner: Vec<u8> = it.take_while(|&&b| b != close).copied().collect();
    let Ok(inner) = std::str::from_utf8(&inner) else {
        return Ok(None);
    };
    Ok(inner
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| t.strip_suffix('L').unwrap_or(t).parse::<u64>().ok())
        .collect())
}

fn read_array(path: &Path, allow_int: bool) -> Result<Array> {
    let bytes = fs::read(path).map_err(|cause| DataError::Io {
        action: "reading",
        path: path.to_path_buf(),
        cause,
    })?;
    if let Some(shape) = header_shape(&bytes).map_err(|m| npy_err(path, m))? {
        // npyz multiplies the dimensions unchecked (a panic in debug builds, a wrapped count in
        // release builds); refuse such a shape before it gets there.
        let nonzero = shape.iter().filter(|&&d| d != 0);
        if nonzero
            .clone()
            .try_fold(1u64, |acc, &d| acc.checked_mul(d))
            .is_none()
        {
            return Err(npy_err(
                path,
                format!("shape {shape:?} has more elements than a 64-bit count can hold"),
            ));
        }
    }
    let file = npyz::NpyFile::new(&bytes[..])
        .map_err(|e| npy_err(path, format!("not a valid .npy file: {e}")))?;
    let shape = file.shape().to_vec();
    let order = file.order();
    let dtype = file.dtype();
    let expected = if allow_int {
        "float64, float32 or an integer type"
    } else {
        "float64 or float32"
    };
    let DType::Plain(ts) = &dtype else {
        return Err(DataError::NpyDtype {
            path: path.to_path_buf(),
            found: dtype.descr(),
            expected,
        });
    };
    let read_err = |e: std::io::Error| npy_err(path, format!("cannot read data ({e})"));
    let data: Vec<f64> = match (ts.type_char(), ts.size_field()) {
        (TypeChar::Float, 8) => file.into_vec::<f64>().map_err(read_err)?,
        (TypeChar::Float, 4) => file
            .into_vec::<f32>()
            .map_err(read_err)?
            .into_iter()
            .map(f64::from)
            .collect(),
        (TypeChar::Int, 8) if allow_int => conv(file.into_vec::<i64>().map_err(read_err)?),
        (TypeChar::Int, 4) if allow_int => conv(file.into_vec::<i32>().map_err(read_err)?),
        (TypeChar::Int, 2) if allow_int => conv(file.into_vec::<i16>().map_err(read_err)?),
        (TypeChar::Int, 1) if allow_int => conv(file.into_vec::<i8>().map_err(read_err)?),
        (TypeChar::Uint, 8) if allow_int => conv(file.into_vec::<u64>().map_err(read_err)?),
        (TypeChar::Uint, 4) if allow_int => conv(file.into_vec::<u32>().map_err(read_err)?),
        (TypeChar::Uint, 2) if allow_int => conv(file.into_vec::<u16>().map_err(read_err)?),
        (TypeChar::Uint, 1) if allow_int => conv(file.into_vec::<u8>().map_err(read_err)?),
        _ => {
            return Err(DataError::NpyDtype {
                path: path.to_path_buf(),
                found: dtype.descr(),
                expected,
            });
        }
    };
    let expected_len = shape.iter().try_fold(1u64, |acc, &x| acc.checked_mul(x));
    if expected_len != Some(data.len() as u64) {
        return Err(npy_err(
            path,
            format!(
                "shape {shape:?} needs {} values, file holds {}",
                expected_len.map_or("too many".to_string(), |n| n.to_string()),
                data.len()
            ),
        ));
    }
    let data = match order {
        npyz::Order::C => data,
        npyz::Order::Fortran => fortran_to_c(&shape, &data),
    };
    Ok(Array { shape, data })
}

fn conv<T: ToF64>(v: Vec<T>) -> Vec<f64> {
    v.into_iter().map(ToF64::to_f64).collect()
}

/// Integer → f64 for edge types (exact for the small values that pass validation).
trait ToF64 {
    fn to_f64(self) -> f64;
}
macro_rules! to_f64 {
    ($($t:ty),*) => {$(
        impl ToF64 for $t {
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    )*};
}
to_f64!(i8, i16, i32, i64, u8, u16, u32, u64);

fn fortran_to_c(shape: &[u64], data: &[f64]) -> Vec<f64> {
    let dims: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
    let mut out = vec![0.0; data.len()];
    let mut idx = vec![0usize; dims.len()];
    for (c_index, slot) in out.iter_mut().enumerate() {
        // Decompose the C index (last axis fastest) …
        let mut rem = c_index;
        for k in (0..dims.len()).rev() {
            idx[k] = rem % dims[k].max(1);
            rem /= dims[k].max(1);
        }
        // … and recompose it in Fortran order (first axis fastest).
        let mut f_index = 0;
        for k in (0..dims.len()).rev() {
            f_index = f_index * dims[k] + idx[k];
        }
        *slot = data[f_index];
    }
    out
}

fn expect_rank(path: &Path, a: &Array, rank: usize, layout: &str) -> Result<()> {
    if a.shape.len() != rank {
        return Err(DataError::NpyShape {
            path: path.to_path_buf(),
            found: a.shape.clone(),
            expected: layout.to_string(),
        });
    }
    Ok(())
}

/// Imports one split (`loc`, optional `vel`, optional `edges`) as a [`Dataset`].
pub fn import_npy(dir: &Path, split: &str, suffix: &str, opts: &NpyImport) -> Result<Dataset> {
    let paths = NpyPaths::new(dir, split, suffix);
    let loc = read_array(&paths.loc, false)?;
    expect_rank(&paths.loc, &loc, 4, "[S, T, D, N] (4 axes)")?;
    let (s_n, t_n, d_n, n_n) = (
        loc.shape[0] as usize,
        loc.shape[1] as usize,
        loc.shape[2] as usize,
        loc.shape[3] as usize,
    );
    // The shape before anything is allocated for it: a `loc` of shape (10^6, 0, 3, 10^6) holds
    // no values, but its mask alone would be 10^12 booleans (an abort), and a zero axis would
    // make the loops below run for nothing.
    if t_n == 0 || d_n == 0 || n_n == 0 {
        return Err(npy_err(
            &paths.loc,
            format!(
                "shape {:?}: expected at least one frame (T), coordinate (D) and node (N)",
                loc.shape
            ),
        ));
    }
    Dims {
        samples: s_n,
        frames: t_n,
        nodes: n_n,
        state_dims: d_n,
        action_dims: 0,
    }
    .check_buffers()
    .map_err(|e| npy_err(&paths.loc, format!("shape {:?}: {e}", loc.shape)))?;
    let vel = match opts.vel {
        VelMeaning::Ignore => None,
        _ => {
            let v = read_array(&paths.vel, false)?;
            expect_rank(&paths.vel, &v, 4, "[S, T, D', N] (4 axes)")?;
            if v.shape[0] != loc.shape[0]
                || v.shape[1] != loc.shape[1]
                || v.shape[3] != loc.shape[3]
            {
                return Err(DataError::NpyShape {
                    path: paths.vel.clone(),
                    found: v.shape.clone(),
                    expected: format!(
                        "[S={s_n}, T={t_n}, D', N={n_n}] to match {}",
                        paths.loc.display()
                    ),
                });
            }
            Some(v)
        }
    };
    let edges = if paths.edges.exists() {
        let e = read_array(&paths.edges, true)?;
        let want = [loc.shape[0], loc.shape[3], loc.shape[3]];
        if e.shape != want {
            return Err(DataError::NpyShape {
                path: paths.edges.clone(),
                found: e.shape.clone(),
                expected: format!(
                    "[S={s_n}, N={n_n}, N={n_n}] to match {}",
                    paths.loc.display()
                ),
            });
        }
        let mut out = Vec::with_capacity(e.data.len());
        for (k, &v) in e.data.iter().enumerate() {
            if !(v.fract() == 0.0 && (0.0..=255.0).contains(&v)) {
                return Err(DataError::BadEdgeValue {
                    path: paths.edges.clone(),
                    sample: k / (n_n * n_n),
                    row: (k / n_n) % n_n,
                    col: k % n_n,
                    value: v,
                });
            }
            out.push(v as u8);
        }
        Some(out)
    } else {
        None
    };
    let loc_at =
        |s: usize, t: usize, d: usize, n: usize| loc.data[((s * t_n + t) * d_n + d) * n_n + n];
    // Node mask.
    let mut mask = vec![true; s_n * n_n];
    if opts.infer_mask {
        for s in 0..s_n {
            for n in 0..n_n {
                let all_zero = (0..t_n).all(|t| (0..d_n).all(|d| loc_at(s, t, d, n) == 0.0));
                mask[s * n_n + n] = !all_zero;
            }
        }
    }
    let dv = vel.as_ref().map_or(0, |v| v.shape[2] as usize);
    let vel_at = |s: usize, t: usize, d: usize, n: usize| {
        vel.as_ref()
            .map_or(0.0, |v| v.data[((s * t_n + t) * dv + d) * n_n + n])
    };
    let (state_dims, action_dims) = match opts.vel {
        VelMeaning::Velocities => (d_n + dv, 0),
        VelMeaning::Actions => (d_n, dv),
        VelMeaning::Ignore => (d_n, 0),
    };
    let dims = Dims {
        samples: s_n,
        frames: t_n,
        nodes: n_n,
        state_dims,
        action_dims,
    };
    let mut state = Vec::with_capacity(dims.state_len());
    for s in 0..s_n {
        for t in 0..t_n {
            for n in 0..n_n {
                for d in 0..d_n {
                    state.push(loc_at(s, t, d, n) as f32);
                }
                if opts.vel == VelMeaning::Velocities {
                    for d in 0..dv {
                        let v = vel_at(s, t, d, n);
                        if v != 0.0 && !mask[s * n_n + n] {
                            // An absent node holds zeros (every model and metric relies on
                            // it); keeping this value or dropping it silently would both be
                            // wrong, so the file is named instead.
                            return Err(npy_err(
                                &paths.vel,
                                format!(
                                    "sample {s}, node {n}: its positions are 0 in every frame, so \
                                     it is taken as absent, but its velocity at frame {t}, dim \
                                     {d} is {v}; absent nodes must hold zeros (import without \
                                     mask inference if the node is present)"
                                ),
                            ));
                        }
                        state.push(v as f32);
                    }
                }
            }
        }
    }
    let mut actions = Vec::with_capacity(dims.actions_len());
    if opts.vel == VelMeaning::Actions {
        for s in 0..s_n {
            let present: Vec<usize> = (0..n_n).filter(|&n| mask[s * n_n + n]).collect();
            let first = present.first().copied().unwrap_or(0);
            for t in 0..t_n {
                for d in 0..dv {
                    let a = vel_at(s, t, d, first);
                    for &n in &present {
                        let v = vel_at(s, t, d, n);
                        if v != a {
                            return Err(DataError::ActionsDifferAcrossNodes {
                                path: paths.vel.clone(),
                                sample: s,
                                frame: t,
                                dim: d,
                                first_node: first,
                                node: n,
                                expected: a,
                                found: v,
                            });
                        }
                    }
                    actions.push(a as f32);
                }
            }
        }
    }
    let mut quantities = vec![Quantity::new("position", d_n, opts.position_unit.clone())];
    if opts.vel == VelMeaning::Velocities {
        quantities.push(Quantity::new("velocity", dv, ""));
    }
    Dataset::from_parts(DatasetParts {
        dims,
        quantities,
        state,
        actions,
        edges,
        mask: Some(mask),
        ..DatasetParts::default()
    })
    .map_err(|e| {
        // Name the file the offending value came from.
        let path = match &e {
            DataError::NonFinite {
                field: "state",
                dim,
                ..
            } if *dim >= d_n => &paths.vel,
            DataError::NonFinite {
                field: "actions", ..
            } => &paths.vel,
            DataError::EdgeDiagonal { .. } | DataError::EdgeTouchesAbsentNode { .. } => {
                &paths.edges
            }
            _ => &paths.loc,
        };
        DataError::InvalidFile {
            path: path.clone(),
            cause: Box::new(e),
        }
    })
}

fn write_float(path: &Path, shape: [u64; 4], float: NpyFloat, values: &[f64]) -> Result<()> {
    write_atomic(path, |w| match float {
        NpyFloat::F64 => {
            let mut wr = npyz::WriteOptions::<f64>::new()
                .default_dtype()
                .shape(&shape)
                .writer(w)
                .begin_nd()?;
            wr.extend(values.iter().copied())?;
            wr.finish()
        }
        NpyFloat::F32 => {
            let mut wr = npyz::WriteOptions::<f32>::new()
                .default_dtype()
                .shape(&shape)
                .writer(w)
                .begin_nd()?;
            wr.extend(values.iter().map(|&v| v as f32))?;
            wr.finish()
        }
    })
}

/// Per-process count of [`export_npy`] calls (part of their staged file names).
static STAGED_EXPORTS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Exports a data set (in its current units) as one split in the NRI/SMG layout and returns
/// the paths written (`vel` is not written for [`VelExport::None`], `edges` only if known).
/// Metadata and normalisation statistics are not part of the `.npy` layout and are dropped.
/// A `vel_` or `edges_` file of the same split and suffix that this export would not rewrite
/// is an error ([`DataError::Npy`] naming it), before anything is written: an import would
/// read it back together with the new `loc_` file.
pub fn export_npy(
    ds: &Dataset,
    dir: &Path,
    split: &str,
    suffix: &str,
    opts: &NpyExport,
) -> Result<Vec<PathBuf>> {
    let paths = NpyPaths::new(dir, split, suffix);
    let d = ds.dims();
    let vel = match opts.vel {
        VelExport::Auto if ds.has_actions() => VelExport::Actions,
        VelExport::Auto if ds.quantities().len() > 1 => {
            VelExport::StateAfter(ds.quantities()[0].dims)
        }
        VelExport::Auto => VelExport::None,
        other => other,
    };
    let loc_dims = match vel {
        VelExport::StateAfter(k) => {
            if k == 0 || k >= d.state_dims {
                return Err(DataError::InvalidArgument {
                    field: "state split (VelExport::StateAfter)",
                    expected: format!(
                        "1 to {} (loc gets state dims 0..K, vel the rest of the {})",
                        d.state_dims.saturating_sub(1),
                        d.state_dims
                    ),
                    found: k.to_string(),
                });
            }
            k
        }
        VelExport::Actions if !ds.has_actions() => {
            return Err(DataError::InvalidArgument {
                field: "vel",
                expected: "a data set with actions".into(),
                found: "no actions".into(),
            });
        }
        _ => d.state_dims,
    };
    let (s_n, t_n, n_n) = (d.samples, d.frames, d.nodes);
    let state_block = |from: usize, to: usize| {
        let mut out = Vec::with_capacity(s_n * t_n * (to - from) * n_n);
        for s in 0..s_n {
            for t in 0..t_n {
                for k in from..to {
                    for n in 0..n_n {
                        out.push(f64::from(ds.state_at(s, t, n)[k]));
                    }
                }
            }
        }
        out
    };
    // A vel_ or edges_ file of this split left by an earlier export, which this one does not
    // rewrite, would be read back with the new loc_ file as one data set (another set's
    // actions or graph, silently): refused before anything is written.
    let stale = [
        (
            matches!(vel, VelExport::None | VelExport::Auto),
            &paths.vel,
            "this export writes no vel_ file (no actions or velocities are exported)",
        ),
        (
            ds.edges().is_none(),
            &paths.edges,
            "this export writes no edges_ file (the data set has no graph)",
        ),
    ];
    if let Some((_, path, why)) = stale.iter().find(|(skipped, p, _)| *skipped && p.exists()) {
        return Err(DataError::Npy {
            path: path.to_path_buf(),
            message: format!(
                "exists (from an earlier export?) and {why}; an import of split `{split}` would \
                 combine it with the new files: remove it or export to another directory"
            ),
        });
    }
    fs::create_dir_all(dir).map_err(|cause| DataError::Io {
        action: "creating directory",
        path: dir.to_path_buf(),
        cause,
    })?;
    // Every file goes to a staged name first and all are renamed once all are written: a
    // failed write (disk full, permissions) leaves the split as it was, never a new loc_
    // beside an old vel_/edges_ (the mix the stale-file check above exists to prevent). Only
    // a rename failing between the renames can still leave part of the new split. Staged
    // names are unique per process and call.
    let call = STAGED_EXPORTS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let staged = |p: &Path| {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        p.with_file_name(format!(".{name}.staged-{}-{call}", std::process::id()))
    };
    let mut written = Vec::new();
    let mut staging: Vec<(PathBuf, PathBuf)> = Vec::new();
    let result = (|| -> Result<()> {
        let dims4 = |k: usize| [s_n as u64, t_n as u64, k as u64, n_n as u64];
        staging.push((staged(&paths.loc), paths.loc.clone()));
        write_float(
            &staging[staging.len() - 1].0,
            dims4(loc_dims),
            opts.float,
            &state_block(0, loc_dims),
        )?;
        match vel {
            VelExport::StateAfter(k) => {
                staging.push((staged(&paths.vel), paths.vel.clone()));
                write_float(
                    &staging[staging.len() - 1].0,
                    dims4(d.state_dims - k),
                    opts.float,
                    &state_block(k, d.state_dims),
                )?;
            }
            VelExport::Actions => {
                let f_n = d.action_dims;
                let mut out = Vec::with_capacity(s_n * t_n * f_n * n_n);
                for s in 0..s_n {
                    let mask = ds.sample_mask(s);
                    for t in 0..t_n {
                        let a = ds.action_at(s, t);
                        for &af in a {
                            for &present in mask {
                                out.push(if present { f64::from(af) } else { 0.0 });
                            }
                        }
                    }
                }
                staging.push((staged(&paths.vel), paths.vel.clone()));
                write_float(&staging[staging.len() - 1].0, dims4(f_n), opts.float, &out)?;
            }
            VelExport::None | VelExport::Auto => {}
        }
        if let Some(edges) = ds.edges() {
            let shape = [s_n as u64, n_n as u64, n_n as u64];
            staging.push((staged(&paths.edges), paths.edges.clone()));
            write_atomic(&staging[staging.len() - 1].0, |w| {
                let mut wr = npyz::WriteOptions::<i64>::new()
                    .default_dtype()
                    .shape(&shape)
                    .writer(w)
                    .begin_nd()?;
                wr.extend(edges.iter().map(|&e| i64::from(e)))?;
                wr.finish()
            })?;
        }
        Ok(())
    })();
    if let Err(e) = result {
        for (tmp, _) in &staging {
            let _ = fs::remove_file(tmp);
        }
        return Err(e);
    }
    for (k, (tmp, path)) in staging.iter().enumerate() {
        if let Err(cause) = fs::rename(tmp, path) {
            for (tmp, _) in &staging[k..] {
                let _ = fs::remove_file(tmp);
            }
            return Err(DataError::Io {
                action: "renaming the staged export onto",
                path: path.clone(),
                cause,
            });
        }
        written.push(path.clone());
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::finger_nodes;

    fn springs_like() -> Dataset {
        let dims = Dims {
            samples: 2,
            frames: 3,
            nodes: 3,
            state_dims: 4,
            action_dims: 0,
        };
        let mut edges = vec![0u8; 18];
        edges[1] = 1;
        edges[3] = 1;
        edges[9 + 5] = 1;
        edges[9 + 7] = 1;
        Dataset::from_parts(DatasetParts {
            dims,
            quantities: vec![
                Quantity::new("position", 2, ""),
                Quantity::new("velocity", 2, ""),
            ],
            state: (0..dims.state_len())
                .map(|i| (i as f32 * 0.37).cos())
                .collect(),
            edges: Some(edges),
            ..DatasetParts::default()
        })
        .unwrap()
    }

    fn hand_like() -> Dataset {
        // 2 fingers × 2 points, 3-D positions, 2 actions; finger 1 absent in sample 1.
        let dims = Dims {
            samples: 2,
            frames: 4,
            nodes: 4,
            state_dims: 3,
            action_dims: 2,
        };
        let mut edges = vec![0u8; 32];
        for s in 0..2 {
            for (i, j) in [(0, 1), (2, 3)] {
                edges[s * 16 + i * 4 + j] = 1;
                edges[s * 16 + j * 4 + i] = 1;
            }
        }
        let ds = Dataset::from_parts(DatasetParts {
            dims,
            quantities: vec![Quantity::new("position", 3, "mm")],
            state: (0..dims.state_len())
                .map(|i| 1.0 + i as f32 * 0.5)
                .collect(),
            actions: (0..dims.actions_len()).map(|i| i as f32 * 0.1).collect(),
            edges: Some(edges),
            ..DatasetParts::default()
        })
        .unwrap();
        let s0 = ds.select(&[0]).unwrap();
        let s1 = ds
            .select(&[1])
            .unwrap()
            .mask_nodes(&finger_nodes(1, 2))
            .unwrap();
        Dataset::concat(&[s0, s1]).unwrap()
    }

    /// A write that fails part-way (here the edges file cannot be staged) leaves the split
    /// as it was: no new loc_ beside the old vel_/edges_, and no staged files behind.
    #[test]
    fn a_failed_export_leaves_the_split_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let ds = springs_like();
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        let loc = dir.path().join("loc_train.npy");
        let before = fs::read(&loc).unwrap();
        let other = ds.select(&[1, 0]).unwrap();
        // Block the staged names of the next few calls (other tests export concurrently).
        let next = STAGED_EXPORTS.load(std::sync::atomic::Ordering::Relaxed);
        let blockers: Vec<PathBuf> = (next..next + 16)
            .map(|c| {
                dir.path().join(format!(
                    ".edges_train.npy.staged-{}-{c}",
                    std::process::id()
                ))
            })
            .collect();
        for b in &blockers {
            fs::create_dir(b).unwrap();
        }
        assert!(export_npy(&other, dir.path(), "train", "", &NpyExport::default()).is_err());
        assert_eq!(fs::read(&loc).unwrap(), before);
        for b in &blockers {
            fs::remove_dir(b).unwrap();
        }
        let left: Vec<String> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.'))
            .collect();
        assert!(left.is_empty(), "{left:?}");
        // Unblocked, the export replaces all three files.
        export_npy(&other, dir.path(), "train", "", &NpyExport::default()).unwrap();
        assert_ne!(fs::read(&loc).unwrap(), before);
        let back = import_npy(dir.path(), "train", "", &NpyImport::default()).unwrap();
        assert_eq!(back.state(), other.state());
    }

    #[test]
    fn springs_layout_round_trips_with_velocities() {
        let dir = tempfile::tempdir().unwrap();
        let ds = springs_like();
        let written =
            export_npy(&ds, dir.path(), "train", "_springs3", &NpyExport::default()).unwrap();
        assert_eq!(written.len(), 3);
        assert!(dir.path().join("loc_train_springs3.npy").exists());
        let back = import_npy(dir.path(), "train", "_springs3", &NpyImport::default()).unwrap();
        assert_eq!(back, ds);
        // A node whose positions are all 0 is taken as absent; non-zero velocities there are
        // refused naming the file and the place (they reached the models as an absent node's
        // values before).
        let paths = NpyPaths::new(dir.path(), "train", "_springs3");
        let mut loc = read_array(&paths.loc, false).unwrap();
        let [_, t_n, d_n, n_n] =
            [loc.shape[0], loc.shape[1], loc.shape[2], loc.shape[3]].map(|x| x as usize);
        for t in 0..t_n {
            for d in 0..d_n {
                loc.data[((t_n + t) * d_n + d) * n_n + 2] = 0.0; // sample 1, node 2
            }
        }
        let shape: [u64; 4] = [loc.shape[0], loc.shape[1], loc.shape[2], loc.shape[3]];
        write_float(&paths.loc, shape, NpyFloat::F64, &loc.data).unwrap();
        let e = import_npy(dir.path(), "train", "_springs3", &NpyImport::default()).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("vel_train_springs3.npy") && msg.contains("sample 1, node 2"),
            "{msg}"
        );
        // float32 files read back to the same f32 values.
        let dir32 = tempfile::tempdir().unwrap();
        let opts = NpyExport {
            float: NpyFloat::F32,
            ..NpyExport::default()
        };
        export_npy(&ds, dir32.path(), "valid", "", &opts).unwrap();
        assert_eq!(
            import_npy(dir32.path(), "valid", "", &NpyImport::default()).unwrap(),
            ds
        );
    }

    #[test]
    fn layout_puts_features_before_nodes() {
        let dir = tempfile::tempdir().unwrap();
        let ds = springs_like();
        export_npy(&ds, dir.path(), "test", "", &NpyExport::default()).unwrap();
        let loc = read_array(&dir.path().join("loc_test.npy"), false).unwrap();
        assert_eq!(loc.shape, vec![2, 3, 2, 3]);
        // loc[s=1, t=2, d=1, n=0] == state[1, 2, 0, 1]
        assert_eq!(
            loc.data[((3 + 2) * 2 + 1) * 3],
            f64::from(ds.state_at(1, 2, 0)[1])
        );
        let vel = read_array(&dir.path().join("vel_test.npy"), false).unwrap();
        assert_eq!(
            vel.data[((3 + 2) * 2 + 1) * 3 + 2],
            f64::from(ds.state_at(1, 2, 2)[3])
        );
    }

    #[test]
    fn an_export_refuses_to_leave_an_earlier_vel_file_beside_its_loc_file() {
        let dir = tempfile::tempdir().unwrap();
        let ds = hand_like();
        export_npy(&ds, dir.path(), "x", "", &NpyExport::default()).unwrap();
        let loc = dir.path().join("loc_x.npy");
        let before = std::fs::read(&loc).unwrap();
        // Re-exported without its actions: the old vel_ file would be imported with it.
        let none = NpyExport {
            vel: VelExport::None,
            ..NpyExport::default()
        };
        let e = export_npy(&ds, dir.path(), "x", "", &none)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("vel_x.npy") && e.contains("writes no vel_ file"),
            "{e}"
        );
        assert_eq!(std::fs::read(&loc).unwrap(), before, "nothing written");
        // Without the old file the export goes ahead.
        std::fs::remove_file(dir.path().join("vel_x.npy")).unwrap();
        let written = export_npy(&ds, dir.path(), "x", "", &none).unwrap();
        assert_eq!(written, vec![loc, dir.path().join("edges_x.npy")]);
        // Another split's files are not in the way.
        export_npy(&ds, dir.path(), "y", "", &NpyExport::default()).unwrap();
        export_npy(&ds, dir.path(), "x", "", &none).unwrap();
    }

    #[test]
    fn smg_layout_round_trips_with_actions_and_padded_fingers() {
        let dir = tempfile::tempdir().unwrap();
        let ds = hand_like();
        export_npy(&ds, dir.path(), "test", "_softtt", &NpyExport::default()).unwrap();
        let vel = read_array(&dir.path().join("vel_test_softtt.npy"), false).unwrap();
        assert_eq!(vel.shape, vec![2, 4, 2, 4]);
        let opts = NpyImport {
            vel: VelMeaning::Actions,
            infer_mask: true,
            position_unit: "mm".into(),
        };
        let back = import_npy(dir.path(), "test", "_softtt", &opts).unwrap();
        assert_eq!(back.sample_mask(1), &[true, true, false, false]);
        assert_eq!(back, ds);
    }

    #[test]
    fn import_errors_name_file_and_location() {
        let dir = tempfile::tempdir().unwrap();
        let ds = hand_like();
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        let paths = NpyPaths::new(dir.path(), "train", "");
        let actions = NpyImport {
            vel: VelMeaning::Actions,
            ..NpyImport::default()
        };
        // Actions that differ between nodes.
        let mut vel = read_array(&paths.vel, false).unwrap();
        vel.data[((4 + 1) * 2) * 4 + 1] += 1.0; // sample 1, frame 1, dim 0, node 1
        write_float(&paths.vel, [2, 4, 2, 4], NpyFloat::F64, &vel.data).unwrap();
        match import_npy(dir.path(), "train", "", &actions) {
            Err(DataError::ActionsDifferAcrossNodes {
                sample: 1,
                frame: 1,
                dim: 0,
                node: 1,
                first_node: 0,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        // vel with the wrong node count.
        write_float(&paths.vel, [2, 4, 1, 8], NpyFloat::F64, &vel.data).unwrap();
        let err = import_npy(dir.path(), "train", "", &actions).unwrap_err();
        assert!(matches!(err, DataError::NpyShape { .. }));
        assert!(err.to_string().contains("vel_train.npy"));
        // Non-integer edge types.
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        write_atomic(&paths.edges, |w| {
            let mut wr = npyz::WriteOptions::<f64>::new()
                .default_dtype()
                .shape(&[2, 4, 4])
                .writer(w)
                .begin_nd()?;
            wr.extend((0..32).map(|i| if i == 20 { 0.5 } else { 0.0 }))?;
            wr.finish()
        })
        .unwrap();
        match import_npy(dir.path(), "train", "", &actions) {
            Err(DataError::BadEdgeValue {
                sample: 1,
                row: 1,
                col: 0,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        // Integer loc files are not positions.
        write_atomic(&paths.loc, |w| {
            let mut wr = npyz::WriteOptions::<i32>::new()
                .default_dtype()
                .shape(&[2, 4, 3, 4])
                .writer(w)
                .begin_nd()?;
            wr.extend(0..96)?;
            wr.finish()
        })
        .unwrap();
        assert!(matches!(
            import_npy(dir.path(), "train", "", &actions),
            Err(DataError::NpyDtype { .. })
        ));
        // Truncated and garbage files.
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        let bytes = fs::read(&paths.loc).unwrap();
        fs::write(&paths.loc, &bytes[..bytes.len() - 9]).unwrap();
        assert!(matches!(
            import_npy(dir.path(), "train", "", &actions),
            Err(DataError::Npy { .. })
        ));
        fs::write(&paths.loc, b"hello").unwrap();
        assert!(matches!(
            import_npy(dir.path(), "train", "", &actions),
            Err(DataError::Npy { .. })
        ));
        // Missing files.
        assert!(matches!(
            import_npy(dir.path(), "nope", "", &actions),
            Err(DataError::Io { .. })
        ));
    }

    /// A `.npy` file (format 1.0) with the given header dictionary and `data` after it.
    fn raw_npy(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut h = dict.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(data);
        b
    }

    /// A later 'shape' key with an overflowing shape (npyz reads the last one) is refused
    /// naming the file, not passed to npyz behind a harmless first 'shape' (a panic in debug
    /// builds).
    #[test]
    fn a_duplicate_shape_key_cannot_hide_an_overflowing_shape() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("twice.npy");
        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), \
                    'shape': (4294967296, 4294967296, 16), }";
        fs::write(&path, raw_npy(dict, &[0u8; 8])).unwrap();
        match read_array(&path, false) {
            Err(e @ DataError::Npy { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("twice.npy") && msg.contains("more than once"),
                    "{msg}"
                );
            }
            other => panic!("{:?}", other.map(|a| a.shape)),
        }
    }

    #[test]
    fn header_shapes_are_read_and_overflowing_ones_refused() {
        let d =
            |shape: &str| format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
        assert_eq!(
            header_shape(&raw_npy(&d("(2, 4, 3)"), &[])),
            Ok(Some(vec![2, 4, 3]))
        );
        assert_eq!(header_shape(&raw_npy(&d("(5,)"), &[])), Ok(Some(vec![5])));
        assert_eq!(header_shape(&raw_npy(&d("()"), &[])), Ok(Some(vec![])));
        assert_eq!(
            header_shape(&raw_npy(&d("[7 , 2L]"), &[])),
            Ok(Some(vec![7, 2]))
        );
        let quoted = "{\"shape\" :(3, 1), \"descr\": \"<f4\", \"fortran_order\": False}";
        assert_eq!(header_shape(&raw_npy(quoted, &[])), Ok(Some(vec![3, 1])));
        assert_eq!(header_shape(&raw_npy(&d("'x'"), &[])), Ok(None));
        assert_eq!(header_shape(b"\x93NUMPY\x01"), Ok(None));
        assert_eq!(header_shape(b"not npy"), Ok(None));
        // A second 'shape' (a later key, which npyz would use, or one hidden in a string
        // before the real one) and a header longer than the file are errors.
        let twice = "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'shape': (2, 2), }";
        assert!(header_shape(&raw_npy(twice, &[])).is_err_and(|m| m.contains("more than once")));
        let hidden = "{'descr': '<f8', 'x': \"'shape': (1,)\", 'shape': (9,), }";
        assert!(header_shape(&raw_npy(hidden, &[])).is_err());
        let mut short = raw_npy(&d("(2,)"), &[]);
        short[8..10].copy_from_slice(&u16::MAX.to_le_bytes());
        assert!(header_shape(&short).is_err_and(|m| m.contains("65535 bytes")));
        // A file our own writer made reads back its shape.
        let dir = tempfile::tempdir().unwrap();
        let ok = dir.path().join("ok.npy");
        write_float(&ok, [2, 1, 1, 3], NpyFloat::F64, &[0.0; 6]).unwrap();
        assert_eq!(
            header_shape(&fs::read(&ok).unwrap()),
            Ok(Some(vec![2, 1, 1, 3]))
        );
        // Shapes whose element count overflows 64 bits (also through a zero dimension, which
        // npyz's strides still multiply past): an error naming the file, never a panic.
        for shape in [
            "(4294967296, 4294967296, 16)",
            "(0, 4294967296, 4294967296)",
        ] {
            let path = dir.path().join("huge.npy");
            fs::write(&path, raw_npy(&d(shape), &[0u8; 64])).unwrap();
            match read_array(&path, false) {
                Err(e @ DataError::Npy { .. }) => {
                    let msg = e.to_string();
                    assert!(msg.contains("huge.npy") && msg.contains("64-bit"), "{msg}");
                }
                other => panic!("{shape}: {:?}", other.map(|a| a.shape)),
            }
        }
        // A `loc` with a zero axis holds no values whatever the others: refused on import
        // before its mask (10^12 booleans here) or any loop over the empty axis.
        let empty = raw_npy(&d("(1000000, 0, 3, 1000000)"), &[]);
        fs::write(dir.path().join("loc_train.npy"), empty).unwrap();
        let opts = NpyImport {
            vel: VelMeaning::Ignore,
            ..NpyImport::default()
        };
        match import_npy(dir.path(), "train", "", &opts) {
            Err(e @ DataError::Npy { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("loc_train.npy") && msg.contains("at least one frame"),
                    "{msg}"
                );
            }
            other => panic!("{:?}", other.map(|d| d.dims())),
        }
        // A large but representable shape the data does not fill: the length check reports it.
        let path = dir.path().join("short.npy");
        fs::write(&path, raw_npy(&d("(1048576, 1048576)"), &[0u8; 64])).unwrap();
        assert!(matches!(
            read_array(&path, false),
            Err(DataError::Npy { .. })
        ));
    }

    #[test]
    fn edges_touching_padded_nodes_are_rejected_on_import() {
        let dir = tempfile::tempdir().unwrap();
        let ds = hand_like();
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        let paths = NpyPaths::new(dir.path(), "train", "");
        let mut e = ds.edges().unwrap().to_vec();
        e[16 + 2 * 4 + 3] = 1; // sample 1: edge inside the absent finger
        write_atomic(&paths.edges, |w| {
            let mut wr = npyz::WriteOptions::<i64>::new()
                .default_dtype()
                .shape(&[2, 4, 4])
                .writer(w)
                .begin_nd()?;
            wr.extend(e.iter().map(|&v| i64::from(v)))?;
            wr.finish()
        })
        .unwrap();
        let opts = NpyImport {
            vel: VelMeaning::Actions,
            ..NpyImport::default()
        };
        match import_npy(dir.path(), "train", "", &opts) {
            Err(DataError::InvalidFile { cause, path }) => {
                assert!(matches!(
                    *cause,
                    DataError::EdgeTouchesAbsentNode { sample: 1, .. }
                ));
                assert_eq!(path, paths.edges, "the edges file is named");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_bad_value_names_the_file_it_came_from() {
        let dir = tempfile::tempdir().unwrap();
        let ds = hand_like();
        let paths = NpyPaths::new(dir.path(), "train", "");
        let opts = NpyImport {
            vel: VelMeaning::Velocities,
            ..NpyImport::default()
        };
        // A NaN in vel (read as velocities): the vel file, not loc.
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        let mut vel = read_array(&paths.vel, false).unwrap();
        vel.data[3] = f64::NAN;
        let shape = [vel.shape[0], vel.shape[1], vel.shape[2], vel.shape[3]];
        write_float(&paths.vel, shape, NpyFloat::F64, &vel.data).unwrap();
        match import_npy(dir.path(), "train", "", &opts) {
            Err(DataError::InvalidFile { cause, path }) => {
                assert!(matches!(*cause, DataError::NonFinite { .. }), "{cause}");
                assert_eq!(path, paths.vel);
            }
            other => panic!("{other:?}"),
        }
        // A NaN in loc: loc.
        export_npy(&ds, dir.path(), "train", "", &NpyExport::default()).unwrap();
        let mut loc = read_array(&paths.loc, false).unwrap();
        loc.data[3] = f64::NAN;
        let shape = [loc.shape[0], loc.shape[1], loc.shape[2], loc.shape[3]];
        write_float(&paths.loc, shape, NpyFloat::F64, &loc.data).unwrap();
        match import_npy(dir.path(), "train", "", &opts) {
            Err(DataError::InvalidFile { path, .. }) => assert_eq!(path, paths.loc),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn fortran_order_is_converted() {
        // shape [2, 3]: C data 0..6 is F data [0, 3, 1, 4, 2, 5].
        let f = [0.0, 3.0, 1.0, 4.0, 2.0, 5.0];
        assert_eq!(
            fortran_to_c(&[2, 3], &f),
            vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
        );
    }
}
