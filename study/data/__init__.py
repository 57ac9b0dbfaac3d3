"""Data shipped with the package: patient and therapy tables, sensor and pump limits, k_IS
profiles, the paper's meals, and the identified controller models."""
