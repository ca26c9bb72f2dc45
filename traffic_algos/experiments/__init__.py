"""Experiments on the fast path: evolution (CMA-ES), evaluation, density and delay studies,
fronts, figures and provenance."""
