//! # analysis
//!
//! What meander computes from its results, as pure functions: the derived
//! quantities of MSD curves (D(t), local exponents, long-time D, localisation
//! length, the state of a grid point) and the static continuum percolation of the
//! discs (the threshold n*_c and the meandering line n*_m(R)).
//!
//! It may not do I/O, read a clock or know of campaigns, files or processes: its
//! inputs are curves and numbers, its outputs typed values or typed errors. The
//! report and `meander status` call it; sim-core knows nothing of it.
//!
//! - [`msd`]: fits and states of MSD curves;
//! - [`percolation`]: Newman-Ziff in the continuum, finite-size extrapolation.

pub mod msd;
pub mod percolation;

/// The localisation threshold n*_c: the void percolation threshold of overlapping
/// unit discs (Mertens & Moore 2012, eta_c = pi n*_c = 1.12808737). The paper
/// rounds it to 0.359081.
pub const N_C: f64 = 0.359_081_4;

/// The meandering density n*_m(R) = n_c / (1 + R)^2 (the halo argument: discs of
/// radius 1 + R percolate); R = infinity gives 0.
pub fn meandering_density(n_c: f64, r: f64) -> f64 {
    n_c / ((1.0 + r) * (1.0 + r))
}
