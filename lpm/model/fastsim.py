"""Many crashes at once: the engine of the global search.

``simulate_many`` runs the exact piecewise-linear model with the paper's fixed scheme,

    a_i = -(c(|x_i|) v_i + k(|x_i|) x_i) / m,  x_{i+1} = x_i + dt v_i,  v_{i+1} = v_i + dt a_i,

(or the ``averaged`` scheme: the same steps, the curves averaged over [x_i, x_{i+1}]) for a
whole population of parameter vectors. The model equations are the CasADi functions of
:mod:`lpm.model.equations`, turned into C by CasADi's code generator; a small C loop around
them runs the population over the available cores (OpenMP). The shared library is compiled once and
cached on disk (``$LPM_CACHE_DIR``, default ``~/.cache/lpm``). Without a C compiler the same
CasADi functions run in CasADi's virtual machine, mapped over threads.
"""

from __future__ import annotations

import ctypes
import os
import sys
from functools import lru_cache

import casadi as ca
import numpy as np

from lpm.model.compiled import CompileError, compile_cached
from lpm.model.dynamics import simulator, step_function
from lpm.model.equations import constants_function, n_constants
from lpm.model.parameters import (
    N_PARAMETERS,
    PAPER_CEST,
    PAPER_MASS_KG,
    PAPER_SCALING_SPEEDS_KMH,
    Cest,
)
from lpm.model.vehicle import VehicleModel

_DRIVER = r"""
/* Written in C89 so that CasADi's min/max/abs helpers compile to plain comparisons
   (with C99 they call libm's fmax, fmin, fabs, which are not inlined). Each time step is a
   chain of dependent operations, so candidates are advanced in blocks, step by step: the
   processor then overlaps the independent chains of a block. */
#define LPM_BLOCK 16
void lpm_simulate_many(long long n_candidates, long long n_steps, const double* theta,
                       double impact_speed_kmh, double mass_kg, const double* cest,
                       const double* speeds_kmh, double dt, double* out) {
  long long first;
  #pragma omp parallel for schedule(dynamic, 4)
  for (first = 0; first < n_candidates; first += LPM_BLOCK) {
    double q[LPM_BLOCK][LPM_N_CONSTANTS], w[64], x[LPM_BLOCK], v[LPM_BLOCK], a[LPM_BLOCK];
    double x_next;
    casadi_int iw[8];
    const double* arg[5];
    double* res[1];
    long long i, j, n = n_candidates - first < LPM_BLOCK ? n_candidates - first : LPM_BLOCK;
    arg[1] = &impact_speed_kmh; arg[2] = cest; arg[3] = speeds_kmh;
    for (j = 0; j < n; ++j) {
      arg[0] = theta + (first + j) * 18;
      res[0] = q[j];
      LPM_COEF(arg, res, iw, w, 0);
      x[j] = 0.0;
      v[j] = impact_speed_kmh / 3.6;
    }
    arg[3] = &mass_kg; arg[4] = &dt;
    for (i = 0; i < n_steps; ++i) {
      for (j = 0; j < n; ++j) {
        out[(first + j) * n_steps + i] = x[j];
        arg[0] = x + j; arg[1] = v + j; arg[2] = q[j]; res[0] = a + j;
        LPM_ACC(arg, res, iw, w, 0);
        x_next = x[j] + dt * v[j];
        v[j] += dt * a[j];
        x[j] = x_next;
      }
    }
  }
}
"""
# -fno-semantic-interposition lets gcc inline the generated functions into the driver loop.
_FLAGS = ["-std=gnu89", "-O3", "-fPIC", "-fno-semantic-interposition", "-shared", "-fopenmp"]


SCHEMES = ("euler", "averaged")  # the schemes whose step is x+ = x + dt v, v+ = v + dt a


def _acceleration_function(integrator: str) -> ca.Function:
    """``acc(x, v, constants, mass_kg, dt) -> a`` of the paper's model (no effects): the
    acceleration a scheme of :data:`SCHEMES` steps the velocity with."""
    x, v, m, dt = (ca.SX.sym(name) for name in ("x", "v", "mass_kg", "dt"))
    constants = ca.SX.sym("constants", n_constants("exact"))
    step = step_function((), "exact", integrator)
    _, acc = step(ca.vertcat(x, v), constants, m, dt, 0.0, ca.SX(0, 1))
    return ca.Function(f"acc_{integrator}", [x, v, constants, m, dt], [acc])


def _generated_source(integrator: str) -> str:
    acc, coef = _acceleration_function(integrator), constants_function("exact")
    for function in (acc, coef):
        if function.sz_w() > 64 or function.sz_iw() > 8:
            raise RuntimeError(f"work vector of {function.name()} exceeds the driver's buffers")
    generator = ca.CodeGenerator(
        "lpm_fastsim.c", {"with_header": False, "casadi_int": "long long int"}
    )
    generator.add(acc)
    generator.add(coef)
    defines = (
        f"#define LPM_N_CONSTANTS {acc.size1_in(2)}\n#define LPM_COEF {coef.name()}\n"
        f"#define LPM_ACC {acc.name()}\n"
    )
    return generator.dump() + defines + _DRIVER


@lru_cache(maxsize=2)
def _compiled_library(integrator: str = "euler") -> ctypes.CDLL | None:
    """Compile (once, cached on disk) and load the C simulation of a scheme; None without a
    compiler."""
    try:
        stem = "fastsim" if integrator == "euler" else f"fastsim_{integrator}"
        target = compile_cached(_generated_source(integrator), stem, _FLAGS)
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
        ctypes.c_double,
        ctypes.c_double,
        pointer,
        pointer,
        ctypes.c_double,
        pointer,
    ]
    library.lpm_simulate_many.restype = None
    return library


def _as_pointer(array: np.ndarray):
    return array.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def simulate_many(
    theta: np.ndarray,
    impact_speed_kmh: float,
    n_steps: int,
    *,
    mass_kg: float = PAPER_MASS_KG,
    dt_s: float = 1.25e-3,
    cest: Cest | None = None,
    scaling_speeds_kmh: tuple[float, float, float] = PAPER_SCALING_SPEEDS_KMH,
    backend: str = "auto",
    integrator: str = "euler",
) -> np.ndarray:
    """Displacement of many candidate models in one crash.

    Parameters
    ----------
    theta : numpy.ndarray
        Shape (P, 18), parameters in Table 1 order (a single (18,) vector is accepted too).
    impact_speed_kmh : float
        Impact speed [km/h].
    n_steps : int
        Samples to return, the first at impact (x = 0).
    mass_kg : float
        Vehicle mass [kg].
    dt_s : float
        Step [s].
    cest : Cest, optional
        Estimated maximum crush; None means the paper's Eq. 7.
    scaling_speeds_kmh : tuple of float
        The three speeds of the scaling functions.
    backend : {"auto", "c", "casadi"}
        The compiled C loop (``auto`` falls back to CasADi's VM without a compiler).
    integrator : {"euler", "averaged"}
        The scheme (:mod:`lpm.model.dynamics`).

    Returns
    -------
    numpy.ndarray
        Displacement [m] of shape (P, n_steps), column 0 at x = 0.
    """
    theta = np.ascontiguousarray(np.atleast_2d(theta), dtype=float)
    if theta.ndim != 2 or theta.shape[1] != N_PARAMETERS:
        raise ValueError(f"theta must have shape (P, {N_PARAMETERS}), got {theta.shape}")
    if n_steps < 1:
        raise ValueError("n_steps must be positive")
    if integrator not in SCHEMES:
        raise ValueError(f"simulate_many runs the schemes {', '.join(SCHEMES)}, not {integrator}")
    cest = cest or PAPER_CEST
    library = _compiled_library(integrator) if backend in ("auto", "c") else None
    if library is None and backend == "c":
        raise RuntimeError("the compiled backend is not available")
    if library is None:
        return _simulate_many_vm(
            theta, impact_speed_kmh, n_steps, mass_kg, dt_s, cest, scaling_speeds_kmh, integrator
        )
    out = np.empty((theta.shape[0], n_steps))
    cest_abc = np.ascontiguousarray(cest.as_array())
    speeds = np.ascontiguousarray(scaling_speeds_kmh, dtype=float)
    library.lpm_simulate_many(
        theta.shape[0],
        n_steps,
        _as_pointer(theta),
        float(impact_speed_kmh),
        float(mass_kg),
        _as_pointer(cest_abc),
        _as_pointer(speeds),
        float(dt_s),
        _as_pointer(out),
    )
    return out


def _simulate_many_vm(theta, impact_speed_kmh, n_steps, mass_kg, dt_s, cest, speeds, integrator):
    model = VehicleModel(
        theta=theta[0], mass_kg=mass_kg, cest=cest, scaling_speeds_kmh=speeds, dt_s=dt_s
    )
    sim = simulator(max(n_steps, 2), (), "exact", integrator)
    batch = sim.map(theta.shape[0], "thread", os.cpu_count() or 1)
    x, _, _ = batch(
        theta.T, np.zeros((0, theta.shape[0])), *model.crash_inputs(impact_speed_kmh), 0.0
    )
    return np.asarray(x).reshape(theta.shape[0], -1)[:, :n_steps]
