//! Measurements the commissioning run judges: pure functions on recorded time
//! series (no I/O), each returning its spectra for plotting and its verdicts.

pub mod acceptance;
