//! The parameter store: named tensors with stable names and dense ids.

use std::collections::HashMap;

use faer::Mat;
use smg_autodiff::{ParamId, Scalar};

use crate::error::NnError;

/// Whether a stored tensor is trained by the optimiser or is running state (BatchNorm
/// statistics), saved in checkpoints but never updated by gradients.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Kind {
    /// Trainable parameter.
    Param,
    /// Non-trainable state.
    Buffer,
}

/// The most scalars (parameters and buffers together) one [`ParamStore`] may hold: 2³¹, 8 GiB
/// of `f32`. The layers check it with [`ParamStore::check_room`] before they allocate, so a
/// configuration asking for more — a mistyped width, a hand-edited model file — is an error
/// ([`NnError::TooLarge`]) instead of a failed allocation.
pub const MAX_STORE_ELEMENTS: usize = 1 << 31;

/// The largest size a model configuration may give one dimension — a width, a frame count, a
/// node or feature count, a number of edge types or layers: 2²⁰. Model constructors refuse
/// larger values, so the products of up to three of them that size their layers cannot
/// overflow; [`MAX_STORE_ELEMENTS`] then bounds what the layers allocate.
pub const MAX_DIM: usize = 1 << 20;

/// Named tensors of a model. Names are stable (`encoder.mlp1.fc1.weight`), ids are dense and
/// follow registration order, so the same construction code gives the same ids.
#[derive(Clone, Debug, Default)]
pub struct ParamStore<T: Scalar = f32> {
    names: Vec<String>,
    kinds: Vec<Kind>,
    values: Vec<Mat<T>>,
    by_name: HashMap<String, ParamId>,
}

impl<T: Scalar> ParamStore<T> {
    /// An empty store.
    pub fn new() -> Self {
        Self {
            names: Vec::new(),
            kinds: Vec::new(),
            values: Vec::new(),
            by_name: HashMap::new(),
        }
    }

    fn insert(&mut self, name: &str, value: Mat<T>, kind: Kind) -> Result<ParamId, NnError> {
        if self.by_name.contains_key(name) {
            return Err(NnError::DuplicateName(name.to_string()));
        }
        let id = ParamId(self.values.len() as u32);
        self.names.push(name.to_string());
        self.kinds.push(kind);
        self.values.push(value);
        self.by_name.insert(name.to_string(), id);
        Ok(id)
    }

    /// Scalars held, parameters and buffers.
    pub fn num_elements(&self) -> usize {
        self.values.iter().map(|m| m.nrows() * m.ncols()).sum()
    }

    /// Checks, before allocating it, that a `rows × cols` tensor (or `count` of them, e.g. a
    /// layer's weight and bias as one call per shape) keeps the store within
    /// [`MAX_STORE_ELEMENTS`].
    ///
    /// # Errors
    /// [`NnError::TooLarge`] naming `name`.
    pub fn check_room(
        &self,
        name: &str,
        rows: usize,
        cols: usize,
        count: usize,
    ) -> Result<(), NnError> {
        let total = rows
            .checked_mul(cols)
            .and_then(|n| n.checked_mul(count))
            .and_then(|n| n.checked_add(self.num_elements()));
        match total {
            Some(t) if t <= MAX_STORE_ELEMENTS => {
                // Within the limit, but the machine may still not have it (an 8 GiB matrix on
                // a small machine, or under `ulimit -v`): ask the allocator first, so that a
                // refusal is an error rather than a failed allocation inside faer.
                let n = rows * cols * count;
                let mut probe: Vec<T> = Vec::new();
                probe
                    .try_reserve_exact(n)
                    .map_err(|_| NnError::OutOfMemory {
                        name: name.to_string(),
                        bytes: n.saturating_mul(std::mem::size_of::<T>()),
                    })
            }
            _ => Err(NnError::TooLarge {
                name: name.to_string(),
                rows,
                cols,
                total: total.unwrap_or(usize::MAX),
                limit: MAX_STORE_ELEMENTS,
            }),
        }
    }

    /// Registers a trainable parameter.
    pub fn add_param(&mut self, name: &str, value: Mat<T>) -> Result<ParamId, NnError> {
        self.insert(name, value, Kind::Param)
    }

    /// Registers non-trainable state (saved in checkpoints, never optimised).
    pub fn add_buffer(&mut self, name: &str, value: Mat<T>) -> Result<ParamId, NnError> {
        self.insert(name, value, Kind::Buffer)
    }

    /// Number of stored tensors.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// `true` when nothing is registered.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The value of `id`.
    ///
    /// # Panics
    /// If `id` was not issued by this store (a programmer error).
    pub fn value(&self, id: ParamId) -> &Mat<T> {
        &self.values[id.index()]
    }

    /// Mutable value of `id`.
    pub fn value_mut(&mut self, id: ParamId) -> &mut Mat<T> {
        &mut self.values[id.index()]
    }

    /// The name of `id`.
    pub fn name(&self, id: ParamId) -> &str {
        &self.names[id.index()]
    }

    /// The kind of `id`.
    pub fn kind(&self, id: ParamId) -> Kind {
        self.kinds[id.index()]
    }

    /// Looks a tensor up by name.
    pub fn id(&self, name: &str) -> Option<ParamId> {
        self.by_name.get(name).copied()
    }

    /// All ids in registration order.
    pub fn ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        (0..self.values.len()).map(|i| ParamId(i as u32))
    }

    /// Ids of trainable parameters in registration order.
    pub fn param_ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        self.ids().filter(|&id| self.kind(id) == Kind::Param)
    }

    /// Number of trainable scalars.
    pub fn num_params(&self) -> usize {
        self.param_ids()
            .map(|id| self.value(id).nrows() * self.value(id).ncols())
            .sum()
    }

    /// Number of trainable scalars whose name starts with `prefix` (e.g. `"encoder."`).
    pub fn num_params_with_prefix(&self, prefix: &str) -> usize {
        self.param_ids()
            .filter(|&id| self.name(id).starts_with(prefix))
            .map(|id| self.value(id).nrows() * self.value(id).ncols())
            .sum()
    }

    /// A stable 64-bit description of the store's layout (names, kinds, shapes), used in
    /// checkpoint headers together with a model's configuration.
    pub fn layout_hash(&self) -> u64 {
        let mut h = crate::checkpoint::Fnv::new();
        for id in self.ids() {
            h.write(self.name(id).as_bytes());
            h.write(&[self.kind(id) as u8]);
            h.write(&(self.value(id).nrows() as u64).to_le_bytes());
            h.write(&(self.value(id).ncols() as u64).to_le_bytes());
        }
        h.finish()
    }

    /// Converts every tensor to another scalar type (e.g. `f32` → `f64` for a gradient check).
    pub fn cast<U: Scalar>(&self) -> ParamStore<U> {
        ParamStore {
            names: self.names.clone(),
            kinds: self.kinds.clone(),
            values: self
                .values
                .iter()
                .map(|m| Mat::from_fn(m.nrows(), m.ncols(), |i, j| U::from_f64(m[(i, j)].to_f64())))
                .collect(),
            by_name: self.by_name.clone(),
        }
    }
}
