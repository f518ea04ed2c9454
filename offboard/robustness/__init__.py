"""Robustness: the fault matrix (`offboard faults`), the endpoint fuzzers and the soak run."""
