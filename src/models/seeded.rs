//! Seeded weights that PyTorch can reproduce exactly, so full-size models can be
//! compared without shipping their weights (`tools/seeded.py` is the same function).
//!
//! For each entry, in any order: seed = FNV-1a 64 of its name's UTF-8 bytes, and the
//! i-th value (row-major) comes from u_i = uniform(seed, i) ∈ [0, 1) (SplitMix64, see
//! `ria_kernels::dropout::uniform`), computed in f64 and rounded to the store's type:
//! - `…running_mean`: 0.2·(2u − 1);  `…running_var`: 0.5 + u;  `…num_batches_tracked`: 0
//! - a batchnorm's `weight` (an entry whose sibling `running_mean` exists): 0.75 + 0.5u;
//!   its `bias`: 0.2·(2u − 1)
//! - any other entry of rank ≥ 2: (2u − 1)·√(3 / fan_in), fan_in = the product of all
//!   dimensions but the first (variance 1/fan_in)
//! - any other rank-1 entry (a bias): 0.1·(2u − 1)

use crate::params::ParamStore;
use crate::tensor::Tensor;
use ria_kernels::dropout::uniform;
use ria_kernels::Float;

pub use crate::rng::fnv1a64;

/// The value of element i of the entry `name` with shape `dims` under the rule above.
fn seeded_values(name: &str, dims: &[usize], is_batchnorm: bool) -> Vec<f64> {
    let seed = fnv1a64(name.as_bytes());
    let n: usize = dims.iter().product();
    let u = |i: usize| uniform(seed, i as u64);
    let leaf = name.rsplit('.').next().unwrap_or(name);
    (0..n)
        .map(|i| match leaf {
            "running_mean" => 0.2 * (2.0 * u(i) - 1.0),
            "running_var" => 0.5 + u(i),
            "num_batches_tracked" => 0.0,
            "weight" if is_batchnorm => 0.75 + 0.5 * u(i),
            "bias" if is_batchnorm => 0.2 * (2.0 * u(i) - 1.0),
            _ if dims.len() >= 2 => {
                let fan_in: usize = dims[1..].iter().product();
                (2.0 * u(i) - 1.0) * (3.0 / fan_in.max(1) as f64).sqrt()
            }
            _ => 0.1 * (2.0 * u(i) - 1.0),
        })
        .collect()
}

/// Overwrites every entry of the store with its seeded values.
pub fn apply_seeded_weights<T: Float>(store: &mut ParamStore<T>) {
    let names: Vec<String> = store.entries().iter().map(|e| e.name.clone()).collect();
    for (i, name) in names.iter().enumerate() {
        let prefix = name.rsplit_once('.').map_or("", |(p, _)| p);
        let is_bn = store.id(&format!("{prefix}.running_mean")).is_some();
        let e = &mut store.entries_mut()[i];
        let values = seeded_values(name, e.value.shape.dims(), is_bn);
        e.value.data = values.into_iter().map(T::from_f64).collect();
    }
}

/// A seeded tensor outside any store (a test input): values (2u − 1)·scale.
pub fn seeded_tensor<T: Float>(name: &str, dims: &[usize], scale: f64) -> Tensor<T> {
    let seed = fnv1a64(name.as_bytes());
    let n: usize = dims.iter().product();
    Tensor::from_vec(dims, (0..n).map(|i| T::from_f64((2.0 * uniform(seed, i as u64) - 1.0) * scale)).collect())
}
