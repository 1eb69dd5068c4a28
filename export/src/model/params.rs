//! Parameter counting: trainable tensors only (batch-norm running statistics excluded), as the
//! paper's and PyTorch's parameter counts are.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

/// Trainable parameter counts of `module`, summed per path prefix of `depth` components
/// (`depth = 1`: per top-level field). Sorted by path.
pub fn trainable_params_by_module<M: Module>(module: &M, depth: usize) -> BTreeMap<String, usize> {
    let mut visitor = Counter { depth, path: Vec::new(), counts: BTreeMap::new() };
    module.visit(&mut visitor);
    visitor.counts
}

/// Total trainable parameters of `module`.
pub fn trainable_params<M: Module>(module: &M) -> usize {
    trainable_params_by_module(module, 0).values().sum()
}

struct Counter {
    depth: usize,
    path: Vec<String>,
    counts: BTreeMap<String, usize>,
}

impl ModuleVisitor for Counter {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let leaf = self.path.last().map(String::as_str).unwrap_or("");
        if leaf == "running_mean" || leaf == "running_var" {
            return;
        }
        let key = self.path[..self.depth.min(self.path.len().saturating_sub(1))].join(".");
        *self.counts.entry(key).or_default() += param.shape().num_elements();
    }
}
