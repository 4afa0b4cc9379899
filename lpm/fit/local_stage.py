"""Stage 2: Ipopt through CasADi on the smooth model, exact derivatives, true constraints.

Decision variables are the free parameters of the model (the paper's and its effects') mapped
to [0, 1] by their bounds (order one). The constraints ``A values <= 0`` (p2 >= p1, p4 >= p3
and a non-decreasing spring) are inequality constraints of the NLP, not a penalty. The
smoothing width is shrunk in steps, each solve starting from the previous answer; the answer is
then judged on the exact model.
"""

from __future__ import annotations

import queue
import re
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from lpm.fit import usable_cores
from lpm.fit.prior import END_SHARE, EndPrior, prior_weight, rms_miss_etot
from lpm.fit.problem import IdentificationProblem, constraint_matrix
from lpm.fit.residuals import Residuals

SMOOTHING_STEPS_M = (3e-2, 3e-3, 3e-4)
# Stop a smoothing step once the objective stagnates: at small widths the discrete-time
# objective is corrugated (each sample crossing a breakpoint adds a kink), so Ipopt's strict
# tolerance is rarely met and further iterations only dither.
STAGNATION = {"acceptable_tol": 1e-3, "acceptable_obj_change_tol": 1e-5, "acceptable_iter": 5}
HESSIANS = ("gauss-newton", "structured-secant", "exact", "limited-memory")
ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# The model's exact flat directions: multiplying a curve's four heights by a and its three speed
# scalings by 1/a changes no force at any speed. Each is (the heights, the scalings, the scaling
# held fixed while it is solved).
FLAT_DIRECTIONS = (
    (("k1_s", "k2_s", "k3_s", "k4_s"), ("h1_k", "h2_k", "h3_k"), "h2_k"),
    (("c1_s", "c2_s", "c3_s", "c4_s"), ("h1_d", "h2_d", "h3_d"), "h2_d"),
)
# The identified Cest's prior of the averaged scheme's defaults: Cest at the top of its range
# costs the Etot of a 0.03 mm rms miss (2.7e-6 over three tests; how it was chosen:
# docs/decisions/cest.md).
CEST_PRIOR_MM = 0.03
# Solves of one smoothing step with the flat directions held (a new round re-centres the answer
# when a bound it could leave along a flat direction holds it).
FLAT_ROUNDS = 3
# A start kept because Ipopt's converged answer from it was no better on the exact model keeps
# that certificate when it beats the answer by at most this much Etot (plus prior): the same
# optimum. What a converged solve resolves is absolute, the stage's default Ipopt tolerance
# (LocalOptions.tol; docs: decisions).
KEPT_START_GAIN = 1e-8
# Ipopt stopped by a limit or without a step: the iterate it returns is a valid point, judged on
# its merits (never counted as converged).
STOPPED_STATUSES = (
    "Maximum_Iterations_Exceeded",
    "Maximum_CpuTime_Exceeded",
    "Maximum_WallTime_Exceeded",
    "Search_Direction_Becomes_Too_Small",
    # Ipopt could not compute a step (or restore feasibility) from its last accepted iterate;
    # that iterate is still a valid point.
    "Error_In_Step_Computation",
    "Restoration_Failed",
)


@dataclass(frozen=True)
class LocalOptions:
    """Settings of the Ipopt stage.

    Attributes
    ----------
    smoothing_steps_m : tuple of float
        Smoothing widths [m] solved in turn (default 3e-2, 3e-3, 3e-4).
    max_iter : int
        Ipopt iterations per smoothing step (default 60; docs: decisions).
    tol : float
        Ipopt tolerance (default 1e-8).
    hessian : {"gauss-newton", "structured-secant", "exact", "limited-memory"}
        Hessian of the Lagrangian. Default Gauss-Newton: 2 J^T J of the residuals, exact
        derivatives of a least-squares objective without its second-order term, which is small
        near a good fit and never indefinite. ``structured-secant`` adds that term as estimated
        from the iterates (:class:`_StructuredSecant`, no extra evaluation; the averaged
        scheme's default, :func:`default_options`); ``exact`` computes it (CasADi; its cost:
        docs/decisions/numerics.md).
    scale_objective : bool
        Divide the objective of each smoothing step by its value at that step's start, so that
        Ipopt's tolerances are relative to Etot (default False; docs: decisions).
    stagnation : bool
        Stop a step once the objective stagnates (Ipopt's ``acceptable_*`` options above,
        default True); False leaves Ipopt's strict tolerance as the only test.
    damping : float
        Levenberg-Marquardt term added to the Gauss-Newton Hessian, 2 (J^T J + damping I), in
        the unit-scaled variables (default 1e-4). The model has exactly flat directions (the
        spring heights and their speed scaling appear only as products), along which a pure
        Gauss-Newton step is unbounded; the damping keeps the steps in proportion.
    ipopt : dict
        Further Ipopt options, passed as they are.
    restart_best : bool
        After every start, solve once more from the best answer (:func:`run_local`): Ipopt's
        barrier, started afresh, moves parameters that converged against a bound back inside,
        so a converged answer on the boundary can still fall (default False).
    agree_rtol : float or None
        Stop the starts of :func:`run_local` once two runs have ended at objectives within
        this relative difference (default None: every start is run).
    hold_flat : bool
        Remove the exact flat directions of :data:`FLAT_DIRECTIONS` (default False): before a
        solve the point is moved along each to the geometric centre of the range the bounds
        allow (Etot does not change), and the middle scaling (h2_k, h2_d) is held at that
        value, so that the NLP has an isolated solution; when the answer sits on a bound that
        the flat direction could leave, it is re-centred and solved again (at most
        :data:`FLAT_ROUNDS` solves). The answer is a first-order point of the full problem:
        along a flat direction the gradient is exactly zero.
    end_prior_mm : float or None
        Append the weak prior of :mod:`lpm.fit.prior` (each curve's change within the last
        0.3 % of Cest) to the residuals, weighted so that a last height doubling at Cest costs
        the Etot of this rms displacement miss [mm] over the identification tests (default
        None: no prior). The runs are ranked, and a start kept, by Etot plus the prior; every
        Etot reported stays Eq. 8 alone. Not with the ``exact`` Hessian (which is Etot's).
    cest_prior_mm : float or None
        Where Cest is identified, append the prior of :mod:`lpm.fit.prior` pulling each
        identified Cest toward the curve through the measured crushes, weighted so that Cest at
        the top of its range costs the Etot of this rms displacement miss [mm] over the
        identification tests (default None: none). It fixes the direction along which the
        curves' end lies beyond every crash. Not with the ``exact`` Hessian.
    threads : int or None
        Threads over which :func:`run_local` solves its starts, each with a solver and compiled
        buffers of its own, so every run is the one a single thread would make (default None:
        :func:`lpm.fit.usable_cores`, 1 in a fleet's worker; 1 solves them in turn, as does
        ``agree_rtol``, whose stop depends on the order). The restart from the best answer
        follows them.
    """

    smoothing_steps_m: tuple[float, ...] = SMOOTHING_STEPS_M
    max_iter: int = 60
    tol: float = 1e-8
    hessian: str = "gauss-newton"
    damping: float = 1e-4
    ipopt: dict = field(default_factory=dict)
    scale_objective: bool = False
    stagnation: bool = True
    restart_best: bool = False
    agree_rtol: float | None = None
    hold_flat: bool = False
    end_prior_mm: float | None = None
    cest_prior_mm: float | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.threads is not None and self.threads < 1:
            raise ValueError("threads must be at least 1")
        if not self.smoothing_steps_m or min(self.smoothing_steps_m) <= 0:
            raise ValueError("smoothing_steps_m must be positive widths")
        if self.hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {', '.join(HESSIANS)}")
        if self.end_prior_mm is not None and not self.end_prior_mm > 0:
            raise ValueError("end_prior_mm must be a positive rms displacement [mm]")
        if self.cest_prior_mm is not None and not self.cest_prior_mm > 0:
            raise ValueError("cest_prior_mm must be a positive rms displacement [mm]")
        priors = self.end_prior_mm is not None or self.cest_prior_mm is not None
        if priors and self.hessian == "exact":
            raise ValueError("the end prior needs a Hessian of its residuals, not 'exact'")


def end_prior(problem: IdentificationProblem, options: LocalOptions) -> EndPrior | None:
    """The prior the options append to a problem's residuals (None without one)."""
    n_tests = len(problem.measurements)
    weight = 0.0 if options.end_prior_mm is None else prior_weight(options.end_prior_mm, n_tests)
    cest_weight = 0.0
    if options.cest_prior_mm is not None and problem.cest_speeds_kmh:
        cest_weight = rms_miss_etot(options.cest_prior_mm, n_tests)
    if weight == 0 and cest_weight == 0:
        return None
    names = problem.names
    cest_ends = tuple(
        (names.index(name), low, high)
        for name, (low, high) in zip(problem.cest_names, problem.cest_bounds_m, strict=True)
    )
    return EndPrior(names, weight, cest_ends, cest_weight)


def default_options(integrator: str = "euler") -> LocalOptions:
    """The Ipopt stage's default settings for a model's integrator.

    The paper's Euler (and RK4) samples the piecewise-linear curves at each step, so its exact
    objective has kinks: the smooth model is solved at shrinking widths, each step stopped once
    it stagnates. The ``averaged`` scheme's objective is continuously differentiable: one solve
    at strict tolerance (no acceptable-level exit, no second-order corrections, the constraints
    being linear), one restart from the best answer, the flat directions held, the end prior of
    :mod:`lpm.fit.prior` at 1 mm (and, where Cest is identified, its Cest prior at
    :data:`CEST_PRIOR_MM`) and the structured secant Hessian (a large-residual problem).
    How each was chosen, with its data: the docs' decisions page.
    """
    if integrator != "averaged":
        return LocalOptions()
    return LocalOptions(
        smoothing_steps_m=SMOOTHING_STEPS_M[-1:],
        max_iter=500,
        hessian="structured-secant",
        stagnation=False,
        ipopt={"acceptable_iter": 0, "max_soc": 0},
        restart_best=True,
        hold_flat=True,
        end_prior_mm=1.0,
        cest_prior_mm=CEST_PRIOR_MM,
    )


@dataclass
class LocalRun:
    """One refinement from one start point."""

    start_objective: float
    values: np.ndarray
    objective: float
    iterations: int
    statuses: list[str]
    seconds: float
    optimality: float = float("nan")
    kept_start: bool = False
    prior: float = 0.0
    # How much better than Ipopt's answer the values returned are, in Etot (plus prior), judged
    # as the runs are (0 unless the start was kept).
    start_gain: float = 0.0

    @property
    def score(self) -> float:
        """What the run minimised, judged on the exact model: Etot plus the prior."""
        return self.objective + self.prior

    @property
    def converged(self) -> bool:
        """The last smoothing step met Ipopt's strict tolerance (``Solve_Succeeded``) and its
        answer is the one returned, or a kept start no better than it beyond
        :data:`KEPT_START_GAIN` (the same optimum): a certified first-order point of the final
        smooth objective."""
        final = bool(self.statuses) and self.statuses[-1] == "Solve_Succeeded"
        return final and self.start_gain <= KEPT_START_GAIN

    @property
    def succeeded(self) -> bool:
        """Every smoothing step ended with an accepted Ipopt status."""
        return all(status in ACCEPTED_STATUSES for status in self.statuses)

    @property
    def usable(self) -> bool:
        """The last step converged, was stopped by a limit or found no further step, and the
        answer is finite; a run that failed otherwise (invalid numbers, an internal error...)
        is never used."""
        final = self.statuses[-1] if self.statuses else "not run"
        finite = bool(np.all(np.isfinite(self.values)) and np.isfinite(self.objective))
        return finite and final in ACCEPTED_STATUSES + STOPPED_STATUSES


@dataclass
class LocalResult:
    """Outcome of stage 2: every start's run, and the end prior's settings (None without
    one: ``end_prior_mm``, the weight w in Etot units, the share of Cest)."""

    runs: list[LocalRun] = field(default_factory=list)
    seconds: float = 0.0
    prior: dict | None = None

    @property
    def best(self) -> LocalRun | None:
        """The usable run with the lowest exact objective (plus the prior, if any)."""
        good = [run for run in self.runs if run.usable]
        return min(good, key=lambda run: run.score) if good else None


class _Interrupted(KeyboardInterrupt):
    """Raised inside an evaluation once Ctrl-C came: the callbacks answer NaN, Ipopt stops."""


# Set once Ctrl-C came during solves of this process: every evaluation of every solver (of
# every thread) then refuses, so each Ipopt stops; cleared by the outermost
# :func:`ctrl_c_stops_solves` once it has raised KeyboardInterrupt.
_INTERRUPTED = threading.Event()


def _on_sigint(number, frame) -> None:
    _INTERRUPTED.set()


@contextmanager
def ctrl_c_stops_solves() -> Iterator[None]:
    """While inside, SIGINT only sets a flag that every evaluation of every solver checks (main
    thread; nested, in another thread or where SIGINT is ignored, nothing changes): a
    KeyboardInterrupt raised inside CasADi's calls would surface as a SystemError in a
    callback, or vanish inside a solver's construction, and the run would go on. On leaving,
    a Ctrl-C that came raises KeyboardInterrupt, whatever finished in the meantime (solves in
    other threads, the construction of a solver)."""
    outermost = threading.current_thread() is threading.main_thread() and signal.getsignal(
        signal.SIGINT
    ) not in (signal.SIG_IGN, _on_sigint)
    if not outermost:
        yield
        return
    previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    except BaseException:
        _INTERRUPTED.clear()
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if _INTERRUPTED.is_set():
        _INTERRUPTED.clear()
        raise KeyboardInterrupt


class _Evaluator:
    """Residuals and Jacobian in the unit-scaled decision variables (the free parameters),
    remembered per point. Once interrupted (Ctrl-C), every evaluation raises
    :class:`_Interrupted`, which the callbacks turn into NaN so that Ipopt stops; the solver
    then raises KeyboardInterrupt (:func:`ctrl_c_stops_solves`; the flag is the process's, so
    every thread's solves stop)."""

    def __init__(
        self,
        problem: IdentificationProblem,
        offset: np.ndarray,
        span: np.ndarray,
        prior: EndPrior | None = None,
        residuals: Residuals | None = None,
    ):
        self.problem = problem
        self.prior = prior
        self.offset, self.span = offset, span
        self.columns = np.nonzero(problem.free)[0]
        # Every entry's value but the free ones', and which are free (read once: the problem's
        # properties build them anew).
        self._fixed_values, self._free = problem.template_vector, problem.free
        self.residuals = residuals or Residuals(
            problem.template, problem.measurements, "smooth", problem.cest_speeds_kmh
        )
        self._key: tuple | None = None
        self._value: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty((0, 0)))
        self._residual_key: tuple | None = None
        self._residual = np.empty(0)
        self._hessian_key: tuple | None = None
        self._hessian = np.empty((0, 0))

    @property
    def interrupted(self) -> bool:
        """Ctrl-C came during solves of this process."""
        return _INTERRUPTED.is_set()

    def twin(self) -> _Evaluator:
        """An evaluator of the same problem for another thread: compiled buffers of its own."""
        return _Evaluator(self.problem, self.offset, self.span, self.prior, self.residuals.twin())

    def full(self, z: np.ndarray) -> np.ndarray:
        """Every parameter's value at decision variables ``z``."""
        values = self._fixed_values.copy()
        values[self._free] = self.offset + self.span * z
        return values

    def value(self, z: np.ndarray, eps: float) -> np.ndarray:
        """Residuals alone (line-search trial points need no Jacobian), remembered for the
        last point: CasADi evaluates the objective again with its gradient at the point Ipopt
        accepted."""
        key = (z.tobytes(), float(eps))
        if key == self._key:
            return self._value[0]
        if key != self._residual_key:
            values = self.full(z)
            r = self._guarded(lambda: self.residuals.residuals(values, eps))
            if self.prior is not None:
                r = np.concatenate([r, self.prior(values)[0]])
            self._residual_key, self._residual = key, r
        return self._residual

    def __call__(self, z: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """Residuals and their Jacobian in z (the prior's appended, if any)."""
        key = (z.tobytes(), float(eps))
        if key != self._key:
            values = self.full(z)
            r, jac = self._guarded(lambda: self.residuals(values, eps))
            if self.prior is not None:
                r_prior, jac_prior = self.prior(values)
                r, jac = np.concatenate([r, r_prior]), np.vstack([jac, jac_prior])
            self._key, self._value = key, (r, jac[:, self.columns] * self.span)
        return self._value

    def hessian(self, z: np.ndarray, eps: float) -> np.ndarray:
        """The exact Hessian of Etot in z (free parameters, unit-scaled)."""
        key = (z.tobytes(), float(eps))
        if key != self._hessian_key:
            _, _, hessian = self._guarded(lambda: self.residuals.second_order(self.full(z), eps))
            scaled = hessian[np.ix_(self.columns, self.columns)] * np.outer(self.span, self.span)
            self._hessian_key, self._hessian = key, scaled
        return self._hessian

    def _guarded(self, evaluate):
        if self.interrupted:
            raise _Interrupted
        try:
            return evaluate()
        except KeyboardInterrupt:
            _INTERRUPTED.set()
            raise _Interrupted from None


class _Callback(ca.Callback):
    """A CasADi function evaluated in Python; subclasses say what it returns."""

    def __init__(
        self,
        name: str,
        evaluator: _Evaluator,
        inputs: list[tuple[str, ca.Sparsity]],
        outputs: list[tuple[str, ca.Sparsity]],
    ) -> None:
        ca.Callback.__init__(self)
        self.evaluator = evaluator
        self.inputs, self.outputs = inputs, outputs
        self.construct(name, {})

    def get_n_in(self) -> int:
        return len(self.inputs)

    def get_n_out(self) -> int:
        return len(self.outputs)

    def get_name_in(self, i: int) -> str:
        return self.inputs[i][0]

    def get_name_out(self, i: int) -> str:
        return self.outputs[i][0]

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return self.inputs[i][1]

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.outputs[i][1]

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        """Evaluate on CasADi's own buffers, without converting to and from ``DM``: each
        input read as an array of its nonzeros (copied: CasADi reuses the memory), each
        nonempty output written in place (NaN once interrupted)."""
        inputs = [np.empty(0) if a is None else np.frombuffer(a, dtype=float).copy() for a in arg]
        try:
            values = self.evaluate(inputs)
        except _Interrupted:
            values = [np.nan] * len(res)
        for buffer, value in zip(res, values, strict=True):
            if buffer is not None:
                np.frombuffer(buffer, dtype=float)[:] = value
        return 0

    def evaluate(self, args: list[np.ndarray]) -> list:
        """Each output's nonzeros (column-major) at ``args`` (subclasses)."""
        raise NotImplementedError

    @staticmethod
    def point(args: list[np.ndarray]) -> tuple[np.ndarray, float]:
        """The decision variables and the smoothing width, the first two inputs."""
        return args[0], float(args[1][0])

    @staticmethod
    def scale(args: list[np.ndarray]) -> float:
        """The objective's divisor, the second NLP parameter."""
        return float(args[1][1])


class _Objective(_Callback):
    """Etot(z) = sum r^2, with its exact gradient 2 r^T J."""

    def __init__(self, evaluator: _Evaluator, size: int) -> None:
        self.size = size
        self._gradient: _Gradient | None = None
        super().__init__(
            "lpm_objective",
            evaluator,
            [("z", ca.Sparsity.dense(size, 1)), ("p", ca.Sparsity.dense(2, 1))],
            [("f", ca.Sparsity.dense(1, 1))],
        )

    def evaluate(self, args):
        r = self.evaluator.value(*self.point(args))
        # A trial point of a diverging crash overflows: Ipopt is told inf and steps back.
        with np.errstate(over="ignore", invalid="ignore"):
            return [r @ r / self.scale(args)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._gradient = _Gradient(name, self.evaluator, self.size, inames, onames)
        return self._gradient


class _Gradient(_Callback):
    """The Jacobian of :class:`_Objective`: 2 r^T J in z; none in the smoothing width, which is
    a fixed parameter of each solve, not a decision (declared structurally zero)."""

    def __init__(self, name, evaluator, size, inames, onames) -> None:
        dense = ca.Sparsity.dense
        super().__init__(
            name,
            evaluator,
            [(inames[0], dense(size, 1)), (inames[1], dense(2, 1)), (inames[2], dense(1, 1))],
            [(onames[0], dense(1, size)), (onames[1], ca.Sparsity(1, 2))],
        )

    def evaluate(self, args):
        r, jac = self.evaluator(*self.point(args))
        return [2.0 * (r @ jac) / self.scale(args), None]


class _Hessian(_Callback):
    """Upper triangle of the Hessian of the Lagrangian Ipopt is given (the constraints are
    linear, so lam_f times the objective's): the Gauss-Newton matrix 2 (J^T J + damping I),
    or with ``exact`` the exact Hessian of Etot, second-order terms of the residuals included
    (the large-residual case of a model that misses an effect)."""

    def __init__(
        self, evaluator: _Evaluator, size: int, n_constraints: int, damping: float, kind: str
    ) -> None:
        self.exact = kind == "exact"
        self._damping_matrix = damping * np.eye(size)
        self._lower = np.tril_indices(size)
        self.secant = _StructuredSecant(size) if kind == "structured-secant" else None
        dense = ca.Sparsity.dense
        super().__init__(
            "lpm_hessian",
            evaluator,
            [
                ("x", dense(size, 1)),
                ("p", dense(2, 1)),
                ("lam_f", dense(1, 1)),
                ("lam_g", dense(n_constraints, 1)),
            ],
            [("triu_hess_gamma_x_x", ca.Sparsity.upper(size))],
        )

    def evaluate(self, args):
        weight = float(args[2][0]) / self.scale(args)
        z, eps = self.point(args)
        if self.exact:
            hessian = self.evaluator.hessian(z, eps)
        else:
            r, jac = self.evaluator(z, eps)
            gauss_newton = jac.T @ jac + self._damping_matrix
            if self.secant is not None:
                gauss_newton = gauss_newton + self.secant.update(z, r, jac)
            hessian = 2.0 * gauss_newton
        # The upper triangle's nonzeros column by column: for a symmetric matrix, the lower
        # triangle's row by row.
        return [weight * hessian[self._lower]]


class _StructuredSecant:
    """The second-order term of the residuals, sum r_i Hess(r_i), estimated from the iterates
    by the structured secant update of Dennis, Gay and Welsch (NL2SOL, ACM TOMS 7, 1981):
    between two points at which the Hessian is asked, s = z+ - z, y = J+^T r+ - J^T r (the
    change of half the gradient) and y# = (J+ - J)^T r+ (the part of it the Gauss-Newton
    term misses); S is sized by min(1, |s^T y#| / |s^T S s|) and updated by the symmetric
    rank-two correction that gives S+ s = y#. An update with y^T s <= 0 is skipped.
    :meth:`reset` starts a solve at S = 0 (Gauss-Newton)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.reset()

    def reset(self) -> None:
        """S = 0, no previous point."""
        self.matrix = np.zeros((self.size, self.size))
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def update(self, z: np.ndarray, r: np.ndarray, jac: np.ndarray) -> np.ndarray:
        """S at point z (residuals r, Jacobian jac), updated from the previous point."""
        if self._previous is not None:
            z_old, r_old, jac_old = self._previous
            s = z - z_old
            y = jac.T @ r - jac_old.T @ r_old
            ys = float(y @ s)
            if ys > 0:
                y_sharp = (jac - jac_old).T @ r
                curvature = float(s @ self.matrix @ s)
                if curvature != 0.0:
                    self.matrix *= min(1.0, abs(float(s @ y_sharp)) / abs(curvature))
                w = y_sharp - self.matrix @ s
                self.matrix += (np.outer(w, y) + np.outer(y, w)) / ys
                self.matrix -= float(w @ s) / ys**2 * np.outer(y, y)
        self._previous = (z.copy(), r.copy(), jac.copy())
        return self.matrix


class LocalSolver:
    """The NLP of stage 2, built once and solved from several starts.

    Parameters
    ----------
    problem : IdentificationProblem
        The model (with its effects), measurements, bounds, fixed parameters and physics
        constraints.
    options : LocalOptions, optional
        Settings (default :func:`default_options` for the model's integrator).
    judge : callable, optional
        ``judge(values) -> Etot`` on the exact model; default the problem's own.
    evaluator : _Evaluator, optional
        Private: the residuals' evaluator of a :meth:`twin` (default: built for the problem).
    """

    def __init__(
        self,
        problem: IdentificationProblem,
        options: LocalOptions | None = None,
        judge: Callable[[np.ndarray], float] | None = None,
        evaluator: _Evaluator | None = None,
    ):
        # Ctrl-C while CasADi builds the NLP (it calls the callbacks' Python methods) is held
        # until the solver is built, then raised.
        with ctrl_c_stops_solves():
            self._build(problem, options, judge, evaluator)

    def _build(
        self,
        problem: IdentificationProblem,
        options: LocalOptions | None,
        judge: Callable[[np.ndarray], float] | None,
        evaluator: _Evaluator | None,
    ) -> None:
        self.problem = problem
        self.options = options or default_options(problem.template.integrator)
        free = problem.free
        self.offset = problem.lower[free]
        self.span = problem.upper[free] - self.offset
        size = self.offset.size
        self.judge = judge or (lambda values: float(problem.total_error(values)[0]))
        self.prior = end_prior(problem, self.options)
        self.evaluator = evaluator or _Evaluator(problem, self.offset, self.span, self.prior)
        self.objective = _Objective(self.evaluator, size)
        z = ca.MX.sym("z", size)
        eps = ca.MX.sym("p", 2)
        rows = constraint_matrix(problem.physics, problem.names)
        self.rows = rows
        # A values <= 0 with values_free = offset + span z, the fixed entries constant.
        fixed = problem.template_vector[~free]
        fixed_part = rows[:, ~free] @ fixed + rows[:, free] @ self.offset
        g = ca.mtimes(ca.DM(rows[:, free] * self.span), z) + ca.DM(fixed_part)
        nlp = {"x": z, "p": eps, "f": self.objective(z, eps), "g": g}
        ipopt = {
            "print_level": 0,
            "max_iter": self.options.max_iter,
            "tol": self.options.tol,
            "sb": "yes",
            **(STAGNATION if self.options.stagnation else {}),
            **self.options.ipopt,
        }
        # No CasADi warning per failed evaluation: after a Ctrl-C every evaluation answers NaN
        # on purpose, and otherwise the statuses say what failed.
        solver_options: dict = {"print_time": False, "show_eval_warnings": False, "ipopt": ipopt}
        self.secant = None
        if self.options.hessian == "limited-memory":
            ipopt["hessian_approximation"] = "limited-memory"
        else:
            self.hessian = _Hessian(
                self.evaluator,
                size,
                rows.shape[0],
                self.options.damping,
                self.options.hessian,
            )
            solver_options["hess_lag"] = self.hessian
            self.secant = self.hessian.secant
        self.solver = ca.nlpsol("local", "ipopt", nlp, solver_options)
        names = [name for name, free_ in zip(problem.names, free, strict=True) if free_]
        self.flat = [
            (
                [names.index(n) for n in heights],
                [names.index(n) for n in scalings],
                names.index(held),
            )
            for heights, scalings, held in FLAT_DIRECTIONS
            if self.options.hold_flat and all(n in names for n in heights + scalings)
        ]

    def twin(self) -> LocalSolver:
        """The same NLP with its own Ipopt instance and compiled buffers (the code is not built
        again), so that two threads can solve at once; a Ctrl-C stops both."""
        return LocalSolver(self.problem, self.options, self.judge, self.evaluator.twin())

    def to_unit(self, values: np.ndarray) -> np.ndarray:
        """Decision variables of a full vector, or of the model's values alone (clipped into
        the bounds)."""
        free_values = self.problem.vectors(values)[0][self.problem.free]
        return np.clip((free_values - self.offset) / self.span, 0.0, 1.0)

    def centred(self, z: np.ndarray) -> np.ndarray:
        """``z`` moved along each flat direction to the geometric centre of the factors a the
        bounds allow (heights times a, scalings divided by a); unchanged where that range is
        empty or unbounded."""
        values = self.offset + self.span * z
        lower, upper = self.offset, self.offset + self.span
        for heights, scalings, _ in self.flat:
            low, high = 0.0, np.inf
            for i in heights:
                if values[i] > 0:
                    low, high = max(low, lower[i] / values[i]), min(high, upper[i] / values[i])
            for j in scalings:
                if values[j] > 0:
                    low = max(low, values[j] / upper[j])
                    high = min(high, values[j] / lower[j]) if lower[j] > 0 else high
            if 0 < low < high < np.inf:
                factor = np.sqrt(low * high)
                values[heights] *= factor
                values[scalings] /= factor
        return np.clip((values - self.offset) / self.span, 0.0, 1.0)

    def _held_back(self, z: np.ndarray) -> bool:
        """A height or scaling sits on a bound that its flat direction could leave."""
        moved = self.centred(z)
        for heights, scalings, _ in self.flat:
            group = heights + scalings
            at_bound = (z[group] >= 1 - 1e-6) | ((z[group] <= 1e-6) & (self.offset[group] > 0))
            if np.any(at_bound) and np.max(np.abs(moved[group] - z[group])) > 1e-6:
                return True
        return False

    def solve(
        self, start: np.ndarray, smoothing_steps_m: tuple[float, ...] | None = None
    ) -> LocalRun:
        """Refine from a full parameter vector through every smoothing step (default the
        options'; the width is a parameter of the NLP, so one solver serves any schedule).

        Raises
        ------
        KeyboardInterrupt
            When Ctrl-C came during a solve (Ipopt itself would only report a failed step).
        """
        started = time.perf_counter()
        z = self.to_unit(start)
        statuses, iterations, optimality = [], 0, float("nan")
        for eps in smoothing_steps_m or self.options.smoothing_steps_m:
            for _ in range(FLAT_ROUNDS if self.flat else 1):
                z = self.centred(z) if self.flat else z
                candidate, stats = self._solve_once(z, eps)
                statuses.append(str(stats.get("return_status", "unknown")))
                iterations += int(stats.get("iter_count", 0))
                optimality = _final_optimality(stats)
                if np.all(np.isfinite(candidate)):
                    z = candidate
                if not self.flat or not self._held_back(z):
                    break
        values = self.evaluator.full(z)
        start_values = self.evaluator.full(self.to_unit(start))
        start_objective, objective = self.judge(start_values), self.judge(values)
        start_prior, prior = self.prior_value(start_values), self.prior_value(values)
        # A refinement never ends worse than a feasible start (judged on the exact model, the
        # prior added): the start, clipped into the bounds, is kept when it is better.
        start_feasible = np.all(self.rows @ start_values <= 1e-9 * np.abs(start_values).max())
        kept_start = bool(
            start_feasible
            and np.isfinite(start_objective)
            and not objective + prior <= start_objective + start_prior
        )
        start_gain = 0.0
        if kept_start:
            answer = objective + prior
            start_gain = answer - start_objective - start_prior
            values, objective, prior = start_values, start_objective, start_prior
            if start_gain > KEPT_START_GAIN:  # the certificate was for the iterate set aside
                optimality = float("nan")
        return LocalRun(
            start_objective,
            values,
            objective,
            iterations,
            statuses,
            time.perf_counter() - started,
            optimality,
            kept_start,
            prior,
            start_gain,
        )

    def prior_value(self, values: np.ndarray) -> float:
        """The prior at every parameter's value (0 without one)."""
        return 0.0 if self.prior is None else self.prior.value(values)

    def _solve_once(self, z: np.ndarray, eps: float) -> tuple[np.ndarray, dict]:
        """One Ipopt solve at smoothing width ``eps`` from ``z`` (the held scalings fixed at
        their values in ``z``): its answer, clipped into the box, and Ipopt's statistics."""
        scale = 1.0
        if self.options.scale_objective:
            r = self.evaluator.value(z, eps)
            scale = float(r @ r) if np.isfinite(r @ r) and r @ r > 0 else 1.0
        if self.secant is not None:
            self.secant.reset()
        lower, upper = np.zeros_like(z), np.ones_like(z)
        held = [index for _, _, index in self.flat]
        lower[held] = upper[held] = z[held]
        try:
            with ctrl_c_stops_solves():
                solution = self.solver(
                    x0=z, p=[eps, scale], lbx=lower, ubx=upper, lbg=-np.inf, ubg=0.0
                )
        except RuntimeError:
            if self.evaluator.interrupted:  # CasADi's report of the refused evaluations
                raise KeyboardInterrupt from None
            raise
        if self.evaluator.interrupted:
            raise KeyboardInterrupt
        return np.clip(np.asarray(solution["x"]).ravel(), 0.0, 1.0), self.solver.stats()


@lru_cache(maxsize=1)
def ipopt_version() -> str:
    """The version of the Ipopt library CasADi ships and calls, read from its file name
    (``libipopt.so.3.14.19``, ``libipopt.3.14.19.dylib``...); "unknown" if none is found."""
    found = []
    for path in Path(ca.__file__).parent.glob("*ipopt*"):
        match = re.fullmatch(r"(?:lib)?ipopt[.-]?(?:so\.)?(\d+(?:\.\d+)+)(?:\.\w+)?", path.name)
        if match:
            found.append(match.group(1))
    return max(found, key=lambda v: [int(p) for p in v.split(".")]) if found else "unknown"


def _final_optimality(stats: dict) -> float:
    """Ipopt's first-order optimality error at its last iterate: the larger of the dual and
    the primal infeasibility, on the NLP as solved (objective divided by its start value)."""
    record = stats.get("iterations") or {}
    dual, primal = record.get("inf_du") or [np.nan], record.get("inf_pr") or [np.nan]
    return float(max(dual[-1], primal[-1]))


def distinct_starts(
    population: np.ndarray, count: int, tolerance: float = 1e-9
) -> list[np.ndarray]:
    """The first ``count`` rows of a ranked population that differ from every earlier pick."""
    picks: list[np.ndarray] = []
    scale = np.maximum(np.abs(population).max(axis=0), 1e-12)
    for row in population:
        if all(np.max(np.abs(row - other) / scale) > tolerance for other in picks):
            picks.append(row)
        if len(picks) == count:
            break
    return picks


def run_local(
    problem: IdentificationProblem, starts: list[np.ndarray], options: LocalOptions | None = None
) -> LocalResult:
    """Refine from each start (until two agree, with ``agree_rtol``; over ``threads`` threads
    without it), then (``restart_best``) once more from the best answer unless that answer is
    a kept start; every Ipopt status is recorded, the runs in the order of their starts.

    Raises
    ------
    KeyboardInterrupt
        When Ctrl-C came at any moment of the stage (:func:`ctrl_c_stops_solves`): while a
        solver was built, during the solves of any thread or between them.
    """
    with ctrl_c_stops_solves():
        return _run_local(problem, starts, options)


def _run_local(
    problem: IdentificationProblem, starts: list[np.ndarray], options: LocalOptions | None
) -> LocalResult:
    """:func:`run_local`'s work."""
    started = time.perf_counter()
    solver = LocalSolver(problem, options)
    threads = min(solver.options.threads or usable_cores(), len(starts))
    runs: list[LocalRun] = []
    if threads > 1 and solver.options.agree_rtol is None:
        runs = _solve_in_threads([solver] + [solver.twin() for _ in range(threads - 1)], starts)
    else:
        for start in starts:
            runs.append(solver.solve(start))
            if _two_agree(runs, solver.options.agree_rtol):
                break
    best = LocalResult(runs).best
    # A best run that kept its start returns a point it was itself solved from: a solve from
    # it would repeat that run (after --stage local --start from an answer, every time).
    if solver.options.restart_best and best is not None and not best.kept_start:
        runs.append(solver.solve(best.values))
    prior = None
    if solver.prior is not None:
        prior = {
            "end_prior_mm": solver.options.end_prior_mm,
            "weight": solver.prior.weight,
            "cest_prior_mm": solver.options.cest_prior_mm,
            "cest_weight": solver.prior.cest_weight,
            "share_of_cest": END_SHARE,
        }
    return LocalResult(runs, time.perf_counter() - started, prior)


def _solve_in_threads(solvers: list[LocalSolver], starts: list[np.ndarray]) -> list[LocalRun]:
    """Every start solved by one of ``solvers``, each in a thread of its own taking the next
    start when it is free; the runs in the order of the starts. Ctrl-C stops every solve (the
    caller's :func:`ctrl_c_stops_solves` installs the handler in the main thread)."""
    free: queue.SimpleQueue[LocalSolver] = queue.SimpleQueue()
    for solver in solvers:
        free.put(solver)

    def solve(start: np.ndarray) -> LocalRun:
        solver = free.get()
        try:
            return solver.solve(start)
        finally:
            free.put(solver)

    with ThreadPoolExecutor(len(solvers), thread_name_prefix="lpm-local") as pool:
        return list(pool.map(solve, starts))


def _two_agree(runs: list[LocalRun], rtol: float | None) -> bool:
    """Two usable runs ended at objectives (plus the prior) within ``rtol`` of each other
    (never without ``rtol``)."""
    found = sorted(run.score for run in runs if run.usable)
    return rtol is not None and any(
        b - a <= rtol * abs(b) for a, b in zip(found[:-1], found[1:], strict=True)
    )
