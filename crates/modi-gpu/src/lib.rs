//! modi-gpu (being built).
