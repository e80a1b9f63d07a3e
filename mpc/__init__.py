"""Optimal control of the SMA wire: NMPC (:mod:`mpc.nmpc`), the whole-run optimum
(:mod:`mpc.oracle`), the self-sensing NMPC (:mod:`mpc.selfsensing`), PID autotuning by
trajectory optimisation and C code generation."""
