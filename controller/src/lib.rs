//! controller library.
