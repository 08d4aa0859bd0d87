"""Compiled (numba) kernels of the TPIK library: private, shared by the modules of
:mod:`controllers.tpik` and of the packages built on it."""
