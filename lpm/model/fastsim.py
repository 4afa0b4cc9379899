"""Many crashes at once: the engine of the global search, the floor, bands and studies.

``simulate_many`` runs the exact model (the paper's or one with effects) with its scheme for a
whole population of parameter vectors. The model's step (:func:`lpm.model.dynamics.step_function`)
and per-crash constants are CasADi SX functions written out as C on vectors of candidates
(:mod:`lpm.model.vector_codegen`: one candidate per vector lane, the operations CasADi's virtual
machine performs, bit for bit but for fmin/fmax of a NaN). A large population's blocks of
candidates are shared by the calling thread and helper threads (:func:`simulation_threads`). The
shared library is compiled once per model structure, scheme and processor level (AVX-512,
AVX2, plain) and cached on disk (``$LPM_CACHE_DIR``, default ``~/.cache/lpm``). Without a C
compiler the same CasADi functions run in CasADi's virtual machine, mapped over threads.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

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
from lpm.model.threads import usable_cores
from lpm.model.vector_codegen import PRELUDE, emit
from lpm.model.vehicle import VehicleModel

_DRIVER = r"""
/* A block simulates LPM_CHAINS x LPM_LANES candidates: LPM_CHAINS independent chains of
   vectors, each holding one candidate per lane (the lanes beyond the last candidate repeat
   the block's first). A time step is a chain of dependent operations: the processor overlaps
   the chains. Steps are taken LPM_UNROLL at a time, which shares what one step computes at
   its end and the next at its start (the averaged scheme's antiderivatives). */
#define LPM_BLOCK (LPM_CHAINS * LPM_LANES)
static void lpm_block(long long first, long long n, long long n_steps, const double* values,
                      const double* start, double v0_kmh, double mass_kg, const double* cest,
                      const double* speeds_kmh, double dt, double* out) {
  long long i, j, count;
  int lane;
  double x[LPM_UNROLL][LPM_BLOCK];
  const lpm_v v0 = LPM_ZERO + v0_kmh, mass = LPM_ZERO + mass_kg, step = LPM_ZERO + dt;
  const lpm_v eps = LPM_ZERO;
@DECLARE
@LOAD
@CONSTANTS
@INVARIANTS
  for (i = 0;; i += count) {
@STORE
    count = 1;
    if (i + LPM_UNROLL < n_steps) {
@STEPS
      count = LPM_UNROLL;
    } else if (i + 1 < n_steps) {
@STEP
    }
    for (lane = 0; lane < n; ++lane)
      for (j = 0; j < count; ++j) out[(first + lane) * n_steps + i + j] = x[j][lane];
    if (i + count >= n_steps) break;
  }
}

/* A population's blocks are taken one by one from a shared counter by the calling thread and
   by the helper threads that are running: the caller waits for the blocks others have taken,
   never for a helper that has not started (on a loaded machine, a time slice). */
typedef struct {
  long long n_candidates, n_steps;
  const double *values, *start;
  double v0_kmh, mass_kg;
  const double *cest, *speeds_kmh;
  double dt;
  double* out;
  long long next, done;
} lpm_job;

static long long lpm_blocks(const lpm_job* job) {
  return (job->n_candidates + LPM_BLOCK - 1) / LPM_BLOCK;
}

void lpm_work(lpm_job* job) {
  long long block;
  while ((block = __atomic_fetch_add(&job->next, 1, __ATOMIC_RELAXED)) < lpm_blocks(job)) {
    long long first = block * LPM_BLOCK;
    long long n = job->n_candidates - first < LPM_BLOCK ? job->n_candidates - first : LPM_BLOCK;
    lpm_block(first, n, job->n_steps, job->values, job->start, job->v0_kmh, job->mass_kg,
              job->cest, job->speeds_kmh, job->dt, job->out);
    __atomic_fetch_add(&job->done, 1, __ATOMIC_RELEASE);
  }
}

void lpm_wait(const lpm_job* job) {
  while (__atomic_load_n(&job->done, __ATOMIC_ACQUIRE) < lpm_blocks(job)) sched_yield();
}
"""
# Vectors of candidates a block advances together, and steps taken together: the fastest
# setting on one core (the timings: docs/decisions/numerics.md).
CHAINS = 2
UNROLL = 2
# -ffp-contract=off: no fused multiply-adds, so that the lanes compute what CasADi's VM does.
_FLAGS = [
    "-std=gnu99",
    "-O3",
    "-fPIC",
    "-shared",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-Wno-psabi",
]


def _steps_function(step: ca.Function, count: int) -> ca.Function:
    """``count`` steps: ``(state, ...) -> (state after them, x after each but the last)``."""
    inputs = step.sx_in()
    state, xs = inputs[0], []
    for _ in range(count):
        state = step(state, *inputs[1:])[0]
        xs.append(state[0])
    return ca.Function(f"{step.name()}_{count}", inputs, [state, ca.vertcat(*xs[:-1])])


def _generated_source(
    effects: Effects, integrator: str, chains: int = CHAINS, unroll: int = UNROLL
) -> str:
    """The C source of the simulation of a model structure and scheme.

    The statements of one chain are written with ``@`` where a variable's name takes the
    chain's suffix and ``LPM_CHAIN`` for its number, then repeated for every chain."""
    step, coef = step_function(effects, "exact", integrator), constants_function("exact")
    n_s, n_q = n_states(effects), n_constants("exact")
    n_values = N_PARAMETERS + n_effect_parameters(effects)

    def named(label):
        return lambda k: f"{label}_{k}@"

    def shared(label):
        return lambda k: label

    constants = emit(
        coef,
        [named("in"), shared("v0"), named("cest"), named("speeds")],
        [named("q")],
        (),
        "c",
        "@",
    )
    step_inputs = [named("s"), named("q"), shared("mass"), shared("step"), shared("eps")]
    step_inputs.append(lambda k: f"in_{N_PARAMETERS + k}@")
    single = emit(step, step_inputs, [named("next"), None], [0], "t", "@")
    steps = emit(
        _steps_function(step, unroll), step_inputs, [named("next"), named("h")], [0], "u", "@"
    )
    states = [f"s_{k}@" for k in range(n_s)]
    vectors = [f"in_{k}@" for k in range(n_values)] + states + [f"q_{k}@" for k in range(n_q)]
    nexts = ", ".join(f"next_{k}@" for k in range(n_s))
    advance = [f"s_{k}@ = next_{k}@;" for k in range(n_s)]
    copy = "memcpy(&x[{row}][LPM_CHAIN * LPM_LANES], &{vector}, sizeof {vector});"
    per_chain = {
        "DECLARE": [f"lpm_v {', '.join(vectors)};"]
        + [f"const lpm_v cest_{k}@ = LPM_ZERO + cest[{k}];" for k in range(3)]
        + [f"const lpm_v speeds_{k}@ = LPM_ZERO + speeds_kmh[{k}];" for k in range(3)],
        "LOAD": [
            "for (lane = 0; lane < LPM_LANES; ++lane) {",
            "const long long c = LPM_CHAIN * LPM_LANES + lane;",
            "const double* row = values + (first + (c < n ? c : 0)) * LPM_N_VALUES;",
        ]
        + [f"in_{k}@[lane] = row[{k}];" for k in range(n_values)]
        + [f"s_{k}@[lane] = start[{k}];" for k in range(n_s)]
        + ["}"],
        "CONSTANTS": constants.hoisted + constants.body,
        "INVARIANTS": single.hoisted + steps.hoisted,
        "STORE": [copy.format(row=0, vector="s_0@")],
        "STEPS": ["{", f"lpm_v {nexts}, {', '.join(f'h_{k}@' for k in range(unroll - 1))};"]
        + steps.body
        + [copy.format(row=k + 1, vector=f"h_{k}@") for k in range(unroll - 1)]
        + advance
        + ["}"],
        "STEP": ["{", f"lpm_v {nexts};", *single.body, *advance, "}"],
    }
    source = _DRIVER
    for key, lines in per_chain.items():
        text = "\n".join(lines)
        expanded = [
            text.replace("@", f"_{chain}").replace("LPM_CHAIN ", f"{chain} ")
            for chain in range(chains)
        ]
        source = source.replace(f"@{key}\n", "\n".join(expanded) + "\n")
    header = f"#include <sched.h>\n#define LPM_CHAINS {chains}\n#define LPM_UNROLL {unroll}\n"
    header += f"#define LPM_N_VALUES {n_values}\n"
    return header + PRELUDE + source


def _vector_flags() -> list[str]:
    """``-march`` of the widest vectors this x86-64 processor runs (x86-64-v4: AVX-512,
    x86-64-v3: AVX2), from ``/proc/cpuinfo``; none elsewhere (the compiler's default
    vectors). The flags are part of the cached library's key."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    match = re.search(r"^flags\s*:(.*)$", text, re.MULTILINE)
    flags = set(match.group(1).split()) if match else set()
    if {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"} <= flags:
        return ["-march=x86-64-v4"]
    if {"avx2", "fma", "bmi1", "bmi2", "movbe", "f16c", "abm"} <= flags:
        return ["-march=x86-64-v3"]
    return []


@lru_cache(maxsize=32)
def _compiled_library(effects: Effects = (), integrator: str = "euler") -> ctypes.CDLL | None:
    """Compile (once, cached on disk) and load the C simulation of a model structure; None
    without a compiler. A compiler that does not know the processor's level compiles for the
    plain one."""
    label = "_".join([integrator, *(effect.name for effect in effects)])
    source = _generated_source(effects, integrator)
    try:
        try:
            target = compile_cached(source, f"fastsim_{label}", _FLAGS + _vector_flags())
        except CompileError:
            target = compile_cached(source, f"fastsim_{label}", _FLAGS)
    except CompileError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else "compilation failed"
        print(f"lpm: note: simulations run in CasADi's VM (slower): {reason}", file=sys.stderr)
        return None
    library = ctypes.CDLL(str(target))
    library.lpm_work.argtypes = library.lpm_wait.argtypes = [ctypes.POINTER(_Job)]
    library.lpm_work.restype = library.lpm_wait.restype = None
    return library


class _Job(ctypes.Structure):
    """A population to simulate: the C driver's ``lpm_job``."""

    _fields_ = [
        ("n_candidates", ctypes.c_longlong),
        ("n_steps", ctypes.c_longlong),
        ("values", ctypes.c_void_p),
        ("start", ctypes.c_void_p),
        ("v0_kmh", ctypes.c_double),
        ("mass_kg", ctypes.c_double),
        ("cest", ctypes.c_void_p),
        ("speeds_kmh", ctypes.c_void_p),
        ("dt", ctypes.c_double),
        ("out", ctypes.c_void_p),
        ("next", ctypes.c_longlong),
        ("done", ctypes.c_longlong),
    ]


# A population of less work than this many candidate-steps is simulated by the calling thread
# alone: starting helpers costs more than they save (a helper that starts late finds no work
# left; the timings: docs/decisions/numerics.md).
PARALLEL_WORK = 2**18


def simulation_threads(n_candidates: int, n_steps: int) -> int:
    """The threads that simulate a population: one level of parallelism only, so 1 when called
    from a thread other than the main one (a refit's or a local stage's thread, which already
    share out the cores) and 1 for less work than :data:`PARALLEL_WORK` candidate-steps, else
    :func:`lpm.model.threads.usable_cores` (1 in a pool's worker, or its thread budget)."""
    if threading.current_thread() is not threading.main_thread():
        return 1
    if n_candidates * n_steps < PARALLEL_WORK:
        return 1
    return usable_cores()


@lru_cache(maxsize=1)
def _helpers() -> ThreadPoolExecutor:
    """Threads that help callers through large populations (started as they are needed)."""
    return ThreadPoolExecutor(os.cpu_count() or 1, "lpm-simulate")


if hasattr(os, "register_at_fork"):  # a forked child has none of its parent's threads
    os.register_at_fork(after_in_child=_helpers.cache_clear)


def _help(library: ctypes.CDLL, job: _Job, arrays: tuple[np.ndarray, ...]) -> None:
    """A helper's part of a job (``arrays``, the job's memory, held until it returns)."""
    library.lpm_work(job)


def _run(library: ctypes.CDLL, job: _Job, threads: int, *arrays: np.ndarray) -> None:
    """Simulate a job on ``threads`` threads: ``threads - 1`` helpers (each holding the job and
    its arrays until it has looked for work) and the calling thread take its blocks; return
    when every block is done."""
    for _ in range(threads - 1):
        _helpers().submit(_help, library, job, arrays)
    library.lpm_work(job)
    library.lpm_wait(job)


@lru_cache(maxsize=1)
def _paper_model() -> VehicleModel:
    return VehicleModel(PAPER_VALUES)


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
        compiler). Safe to call from several threads at once.
    threads : int, optional
        Threads of the compiled loop (default :func:`simulation_threads`); the answer does not
        depend on it.

    Returns
    -------
    numpy.ndarray
        Displacement [m] of shape (P, n_steps), column 0 at x = 0.
    """
    base = model if model is not None else _paper_model()
    given = {"mass_kg": mass_kg, "dt_s": dt_s, "cest": cest, "integrator": integrator}
    given["scaling_speeds_kmh"] = scaling_speeds_kmh
    given = {key: value for key, value in given.items() if value is not None}
    settings = replace(base, **given) if given else base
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
    threads = threads or simulation_threads(values.shape[0], n_steps)
    if library is None:
        return _simulate_many_vm(values, impact_speed_kmh, n_steps, settings, threads)
    out = np.empty((values.shape[0], n_steps))
    v0, mass, cest_abc, speeds, dt = settings.crash_inputs(impact_speed_kmh)
    start = np.array(initial_state(base.effects, v0 / 3.6), dtype=float)
    cest_abc, speeds = np.array(cest_abc, dtype=float), np.array(speeds, dtype=float)
    job = _Job(
        values.shape[0],
        n_steps,
        values.ctypes.data,
        start.ctypes.data,
        float(v0),
        float(mass),
        cest_abc.ctypes.data,
        speeds.ctypes.data,
        float(dt),
        out.ctypes.data,
        0,
        0,
    )
    _run(library, job, threads, values, start, cest_abc, speeds, out)
    return out


def _simulate_many_vm(
    values: np.ndarray, impact_speed_kmh: float, n_steps: int, model: VehicleModel, threads: int
) -> np.ndarray:
    if values.shape[0] == 0:  # CasADi maps over at least one
        return np.empty((0, n_steps))
    sim = simulator(max(n_steps, 2), model.effects, "exact", model.integrator)
    batch = sim.map(values.shape[0], "thread", threads)
    x, _, _ = batch(
        values[:, :N_PARAMETERS].T,
        values[:, N_PARAMETERS:].T,
        *model.crash_inputs(impact_speed_kmh),
        0.0,
    )
    return np.asarray(x).reshape(values.shape[0], -1)[:, :n_steps]
