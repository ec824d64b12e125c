//! modi facade (being built).
