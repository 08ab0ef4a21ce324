//! `mimic reproduce` (issue 6).
pub mod plot;
