//! One thread at a time on burn's random generator.
//!
//! burn's CPU backend draws every random tensor, a module's initial weights among them, from one
//! generator for the whole process, and burn initialises a parameter lazily, on its first use.
//! Sweep jobs run as threads of one process: two BC trainings starting at once drew their
//! weights, on their first forward pass, from each other's stream, so a BC policy depended on
//! which job ran beside it (a final loss of 0.2053 or 0.2830 on the same frames). So a seeded
//! initialisation draws every parameter here, under one lock, and so does every other draw
//! outside a test. What a model's training draws after its initialisation (the CVAE's noise)
//! stays unguarded: it trains in its own stage, with nothing beside it in the process.

use burn::module::{ModuleVisitor, Param};
use burn::prelude::*;
use std::sync::{Mutex, PoisonError};

static GENERATOR: Mutex<()> = Mutex::new(());

/// Seeds the generator with `seed` and initialises the module `init` makes, every parameter
/// drawn now (in the module's own order) with nothing else drawing.
pub fn seeded<M: Module>(device: &Device, seed: u64, init: impl FnOnce() -> M) -> M {
    let _only = GENERATOR.lock().unwrap_or_else(PoisonError::into_inner);
    device.seed(seed);
    let module = init();
    module.visit(&mut Materialise);
    module
}

/// Touches every parameter, which draws the ones not yet initialised.
struct Materialise;

impl ModuleVisitor for Materialise {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        drop(param.val());
    }
    fn visit_int<const D: usize>(&mut self, param: &Param<Tensor<D, Int>>) {
        drop(param.val());
    }
    fn visit_bool<const D: usize>(&mut self, param: &Param<Tensor<D, Bool>>) {
        drop(param.val());
    }
}

/// Runs `draw` with nothing else drawing, from wherever the generator stands: a checkpoint's
/// load (an initialisation, overwritten), so it cannot disturb a seeded one.
pub fn exclusive<T>(draw: impl FnOnce() -> T) -> T {
    let _only = GENERATOR.lock().unwrap_or_else(PoisonError::into_inner);
    draw()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seeded_initialisation_is_the_same_whatever_draws_beside_it() {
        let device = Device::default();
        let init = || crate::model::FlatEnsembleConfig::new(9, 3).with_members(2).with_width(32).init(&device);
        let alone = crate::train::parameters(&seeded(&device, 7, init));
        // Other threads drawing, as other jobs' initialisations and loads do, all through here.
        let beside = std::thread::scope(|s| {
            let loaders: Vec<_> = (0..2).map(|_| s.spawn(|| (0..200).for_each(|_| drop(crate::train::parameters(&seeded(&device, 3, init)))))).collect();
            let got: Vec<_> = (0..50).map(|_| crate::train::parameters(&seeded(&device, 7, init))).collect();
            loaders.into_iter().for_each(|l| l.join().unwrap());
            got
        });
        assert!(beside.iter().all(|p| *p == alone), "a seeded initialisation changed with loads beside it");
    }
}
