"""Build infrastructure: C code generation of CasADi functions, the compile cache, CasADi-specific helpers."""
