//! Arm backends (being written): the simulated arm first.
