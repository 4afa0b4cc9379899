"""Many crashes at once: the engine of the global search, the floor, bands and studies.

``simulate_many`` runs the exact model (the paper's or one with effects) with its scheme for a
whole population of parameter vectors. The model's step (:func:`lpm.model.dynamics.step_function`)
and per-crash constants are CasADi functions turned into C by CasADi's code generator; a small
C loop around them runs the population over the available cores (OpenMP). The shared library
is compiled once per model structure and scheme and cached on disk (``$LPM_CACHE_DIR``, default
``~/.cache/lpm``). Without a C compiler the same CasADi functions run in CasADi's virtual
machine, mapped over threads.
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from dataclasses import replace
from functools import lru_cache

import casadi as ca
import numpy as np

from lpm.fit import usable_cores
from lpm.model.compiled import CompileError, compile_cached
from lpm.model.dynamics import (
    Effects,
    initial_state,
    n_effect_parameters,
    n_states,
    simulator,
    step_function,
)
from lpm.model.equations import constants_function, n_constants
from lpm.model.parameters import N_PARAMETERS, PAPER_VALUES, Cest
from lpm.model.vehicle import VehicleModel

_DRIVER = r"""
/* Written in C89 so that CasADi's min/max/abs helpers compile to plain comparisons
   (with C99 they call libm's fmax, fmin, fabs, which are not inlined). Each time step is a
   chain of dependent operations, so candidates are advanced in blocks, step by step: the
   processor then overlaps the independent chains of a block. */
#define LPM_BLOCK %d
void lpm_simulate_many(long long n_candidates, long long n_steps, const double* values,
                       const double* start, double impact_speed_kmh, double mass_kg,
                       const double* cest, const double* speeds_kmh, double dt, double* out,
                       int n_threads) {
  long long first;
  #pragma omp parallel for schedule(dynamic, %d) num_threads(n_threads)
  for (first = 0; first < n_candidates; first += LPM_BLOCK) {
    double q[LPM_BLOCK][LPM_N_CONSTANTS], s[LPM_BLOCK][LPM_N_STATES], w[LPM_SZ_W];
    double next[LPM_N_STATES], a, eps = 0.0;
    casadi_int iw[LPM_SZ_IW];
    const double* arg[LPM_SZ_ARG];
    double* res[LPM_SZ_RES];
    long long i, j, k, n = n_candidates - first < LPM_BLOCK ? n_candidates - first : LPM_BLOCK;
    for (j = 0; j < n; ++j) {
      arg[0] = values + (first + j) * LPM_N_VALUES;
      arg[1] = &impact_speed_kmh; arg[2] = cest; arg[3] = speeds_kmh;
      res[0] = q[j];
      LPM_COEF(arg, res, iw, w, 0);
      for (k = 0; k < LPM_N_STATES; ++k) s[j][k] = start[k];
    }
    for (i = 0; i < n_steps; ++i) {
      for (j = 0; j < n; ++j) {
        out[(first + j) * n_steps + i] = s[j][0];
        arg[0] = s[j]; arg[1] = q[j]; arg[2] = &mass_kg; arg[3] = &dt; arg[4] = &eps;
        arg[5] = values + (first + j) * LPM_N_VALUES + 18;
        res[0] = next; res[1] = &a;
        LPM_STEP(arg, res, iw, w, 0);
        for (k = 0; k < LPM_N_STATES; ++k) s[j][k] = next[k];
      }
    }
  }
}
"""
BLOCK = 16  # simulations advanced together, step by step
BLOCKS_PER_THREAD = 4  # the loop's chunk: a thread takes this many blocks at a time
# -fno-semantic-interposition lets gcc inline the generated functions into the driver loop.
_FLAGS = ["-std=gnu89", "-O3", "-fPIC", "-fno-semantic-interposition", "-shared", "-fopenmp"]


def _generated_source(effects: Effects, integrator: str) -> str:
    step, coef = step_function(effects, "exact", integrator), constants_function("exact")
    generator = ca.CodeGenerator(
        "lpm_fastsim.c", {"with_header": False, "casadi_int": "long long int"}
    )
    generator.add(step)
    generator.add(coef)
    sizes = {
        "SZ_W": max(f.sz_w() for f in (step, coef)),
        "SZ_IW": max(1, *(f.sz_iw() for f in (step, coef))),
        "SZ_ARG": max(f.sz_arg() for f in (step, coef)),
        "SZ_RES": max(f.sz_res() for f in (step, coef)),
        "N_CONSTANTS": n_constants("exact"),
        "N_STATES": n_states(effects),
        "N_VALUES": N_PARAMETERS + n_effect_parameters(effects),
    }
    defines = "".join(f"#define LPM_{key} {value}\n" for key, value in sizes.items())
    defines += f"#define LPM_COEF {coef.name()}\n#define LPM_STEP {step.name()}\n"
    return generator.dump() + defines + _DRIVER % (BLOCK, BLOCKS_PER_THREAD)


@lru_cache(maxsize=32)
def _compiled_library(effects: Effects = (), integrator: str = "euler") -> ctypes.CDLL | None:
    """Compile (once, cached on disk) and load the C simulation of a model structure; None
    without a compiler."""
    try:
        label = "_".join([integrator, *(effect.name for effect in effects)])
        target = compile_cached(_generated_source(effects, integrator), f"fastsim_{label}", _FLAGS)
    except CompileError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else "compilation failed"
        print(f"lpm: note: simulations run in CasADi's VM (slower): {reason}", file=sys.stderr)
        return None
    library = ctypes.CDLL(str(target))
    pointer = ctypes.POINTER(ctypes.c_double)
    library.lpm_simulate_many.argtypes = [
        ctypes.c_longlong,
        ctypes.c_longlong,
        pointer,
        pointer,
        ctypes.c_double,
        ctypes.c_double,
        pointer,
        pointer,
        ctypes.c_double,
        pointer,
        ctypes.c_int,
    ]
    library.lpm_simulate_many.restype = None
    return library


def simulation_threads(n_candidates: int) -> int:
    """The compiled loop's threads for a population: one level of parallelism only, so 1 when
    called from a thread other than the main one (a refit's or a local stage's thread, which
    already share out the cores) and at most :func:`lpm.fit.usable_cores`, with at least
    :data:`BLOCKS_PER_THREAD` blocks of simulations each: a thread with too little work only
    waits at the loop's end, and on a loaded machine that wait is a scheduler time slice."""
    if threading.current_thread() is not threading.main_thread():
        return 1
    blocks = -(-n_candidates // BLOCK)
    return max(1, min(usable_cores(), blocks // BLOCKS_PER_THREAD))


def _as_pointer(array: np.ndarray):
    return array.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def simulate_many(
    theta: np.ndarray,
    impact_speed_kmh: float,
    n_steps: int,
    *,
    model: VehicleModel | None = None,
    mass_kg: float | None = None,
    dt_s: float | None = None,
    cest: Cest | None = None,
    scaling_speeds_kmh: tuple[float, float, float] | None = None,
    backend: str = "auto",
    integrator: str | None = None,
    threads: int | None = None,
) -> np.ndarray:
    """Displacement of many candidate models in one crash.

    Parameters
    ----------
    theta : numpy.ndarray
        Shape (P, n): every candidate's parameters. Without ``model``, the 18 of Table 1 in
        their order; with it, ``model.parameter_names`` (the 18, then its effects'). A single
        vector is accepted too.
    impact_speed_kmh : float
        Impact speed [km/h].
    n_steps : int
        Samples to return, the first at impact (x = 0).
    model : VehicleModel, optional
        The model whose structure (effects, scheme) and settings are simulated; its parameter
        values are not used. Without it, the paper's model.
    mass_kg, dt_s, cest, scaling_speeds_kmh, integrator : optional
        Vehicle mass [kg], step [s], estimated maximum crush, the three speeds of the scaling
        functions and the scheme (:mod:`lpm.model.dynamics`); default the model's, or without
        one the paper's (1.25 ms, Euler).
    backend : {"auto", "c", "casadi"}
        The compiled C loop over the cores (``auto`` falls back to CasADi's VM without a
        compiler).
    threads : int, optional
        Threads of the compiled loop (default :func:`simulation_threads`); the answer does not
        depend on it.

    Returns
    -------
    numpy.ndarray
        Displacement [m] of shape (P, n_steps), column 0 at x = 0.
    """
    base = model if model is not None else VehicleModel(PAPER_VALUES)
    given = {"mass_kg": mass_kg, "dt_s": dt_s, "cest": cest, "integrator": integrator}
    given["scaling_speeds_kmh"] = scaling_speeds_kmh
    settings = replace(base, **{key: value for key, value in given.items() if value is not None})
    n_values = len(base.parameter_names)
    values = np.ascontiguousarray(np.atleast_2d(theta), dtype=float)
    if values.ndim != 2 or values.shape[1] != n_values:
        raise ValueError(f"theta must have shape (P, {n_values}), got {values.shape}")
    if n_steps < 1:
        raise ValueError("n_steps must be positive")
    library = None
    if backend in ("auto", "c"):
        library = _compiled_library(base.effects, settings.integrator)
    if library is None and backend == "c":
        raise RuntimeError("the compiled backend is not available")
    if library is None:
        return _simulate_many_vm(values, impact_speed_kmh, n_steps, settings)
    out = np.empty((values.shape[0], n_steps))
    v0, mass, cest_abc, speeds, dt = settings.crash_inputs(impact_speed_kmh)
    start = np.ascontiguousarray(initial_state(base.effects, v0 / 3.6), dtype=float)
    library.lpm_simulate_many(
        values.shape[0],
        n_steps,
        _as_pointer(values),
        _as_pointer(start),
        float(v0),
        float(mass),
        _as_pointer(np.ascontiguousarray(cest_abc, dtype=float)),
        _as_pointer(np.ascontiguousarray(speeds, dtype=float)),
        float(dt),
        _as_pointer(out),
        threads or simulation_threads(values.shape[0]),
    )
    return out


def _simulate_many_vm(
    values: np.ndarray, impact_speed_kmh: float, n_steps: int, model: VehicleModel
) -> np.ndarray:
    sim = simulator(max(n_steps, 2), model.effects, "exact", model.integrator)
    batch = sim.map(values.shape[0], "thread", os.cpu_count() or 1)
    x, _, _ = batch(
        values[:, :N_PARAMETERS].T,
        values[:, N_PARAMETERS:].T,
        *model.crash_inputs(impact_speed_kmh),
        0.0,
    )
    return np.asarray(x).reshape(values.shape[0], -1)[:, :n_steps]
