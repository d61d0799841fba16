//! `ParamStore`: every parameter and buffer of a model, in a fixed order, under the reference
//! checkpoint's names (`encoder.layer1.0.conv1.weight`, …).

use std::collections::BTreeMap;

use crate::tensor::Tensor;

/// Index of a tensor in a [`ParamStore`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ParamId(usize);

impl ParamId {
    /// Position in the store's order.
    pub fn index(self) -> usize {
        self.0
    }

    /// The id at position `index` of a store's order (the inverse of [`ParamId::index`]).
    pub(crate) fn from_index(index: usize) -> ParamId {
        ParamId(index)
    }
}

/// What an entry of the store is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Learned by the optimiser (unless frozen with `trainable = false`).
    Param,
    /// State that is saved but never differentiated (BatchNorm running statistics, counters).
    Buffer,
}

#[derive(Clone, Debug)]
struct Entry {
    name: String,
    value: Tensor,
    trainable: bool,
    kind: Kind,
}

/// Ordered, named parameters and buffers.
#[derive(Clone, Debug, Default)]
pub struct ParamStore {
    entries: Vec<Entry>,
    by_name: BTreeMap<String, usize>,
}

impl ParamStore {
    /// An empty store.
    pub fn new() -> Self {
        Self::default()
    }

    fn insert(&mut self, name: &str, value: Tensor, trainable: bool, kind: Kind) -> ParamId {
        assert!(
            !self.by_name.contains_key(name),
            "ParamStore: duplicate name `{name}`"
        );
        self.by_name.insert(name.to_string(), self.entries.len());
        self.entries.push(Entry {
            name: name.to_string(),
            value,
            trainable,
            kind,
        });
        ParamId(self.entries.len() - 1)
    }

    /// Adds a parameter.
    ///
    /// # Panics
    /// If the name is already taken.
    #[track_caller]
    pub fn add(&mut self, name: &str, value: Tensor, trainable: bool) -> ParamId {
        self.insert(name, value, trainable, Kind::Param)
    }

    /// Adds a buffer (never trainable).
    ///
    /// # Panics
    /// If the name is already taken.
    #[track_caller]
    pub fn add_buffer(&mut self, name: &str, value: Tensor) -> ParamId {
        self.insert(name, value, false, Kind::Buffer)
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True if empty.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// All ids in order.
    pub fn ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        (0..self.entries.len()).map(ParamId)
    }

    /// The id of `name`.
    pub fn find(&self, name: &str) -> Option<ParamId> {
        self.by_name.get(name).map(|&i| ParamId(i))
    }

    /// The name of `id`.
    pub fn name(&self, id: ParamId) -> &str {
        &self.entries[id.0].name
    }

    /// The value of `id`.
    pub fn get(&self, id: ParamId) -> &Tensor {
        &self.entries[id.0].value
    }

    /// The value of `id`, mutable (optimiser updates, running statistics, loading).
    pub fn get_mut(&mut self, id: ParamId) -> &mut Tensor {
        &mut self.entries[id.0].value
    }

    /// Whether `id` is trained by the optimiser.
    pub fn is_trainable(&self, id: ParamId) -> bool {
        self.entries[id.0].trainable
    }

    /// The kind of `id`.
    pub fn kind(&self, id: ParamId) -> Kind {
        self.entries[id.0].kind
    }

    /// Freezes or unfreezes a parameter.
    ///
    /// # Panics
    /// If `id` is a buffer and `trainable` is true.
    pub fn set_trainable(&mut self, id: ParamId, trainable: bool) {
        assert!(
            !(trainable && self.entries[id.0].kind == Kind::Buffer),
            "ParamStore: buffer `{}` cannot be trainable",
            self.entries[id.0].name
        );
        self.entries[id.0].trainable = trainable;
    }

    /// Total number of scalar values in trainable parameters.
    pub fn num_trainable(&self) -> usize {
        self.entries
            .iter()
            .filter(|e| e.trainable)
            .map(|e| e.value.numel())
            .sum()
    }
}
