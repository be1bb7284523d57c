//! Python bindings of hmmlfm (skeleton: pyo3 and maturin arrive with the Python wheel issue).
