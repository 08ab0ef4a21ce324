//! plant_sim library.
