"""Conformance checks that any plugin, built-in or third-party, can run on itself.

In the spirit of scikit-learn's ``check_estimator``: each check is a named callable that raises
``AssertionError`` with a message on failure. Use them from pytest::

    from ergoframe.conformance import parametrize_checks

    @parametrize_checks("dynamics", "unicycle")
    def test_conformance(check):
        check()

or from the shell: ``ergoframe check dynamics:unicycle``. Checks are chosen by what the plugin
declares (a controller is run on every installed dynamics model it says it supports; the
saturation check only for controllers that claim ``saturates``).
"""
from __future__ import annotations

import atexit
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from . import registry
from .basis import Basis
from .errors import ErgoframeError, IncompatibleError, PlanningError
from .interfaces import Problem

__all__ = ["Check", "checks", "parametrize_checks", "run_checks"]

KINDS = ("controller", "dynamics", "backend", "robot")


@dataclass
class Check:
    kind: str
    plugin: str
    name: str
    fn: Callable[[], None]

    @property
    def id(self) -> str:
        return f"{self.kind}:{self.plugin}:{self.name}"

    def __call__(self) -> None:
        self.fn()


# -- a small, fixed drawing problem ----------------------------------------------------------
SIZE = (0.18, 0.20)


def _letter_problem(dyn, duration=20.0, dt=0.005, K=10, seed=0, start=(0.5, 0.5)) -> Problem:
    from .target import Target, render_text

    tgt = Target.from_grey(render_text("N", aspect=SIZE[0] / SIZE[1], height_px=200), SIZE, "text:N")
    b = Basis(K, SIZE)
    x0 = dyn.initial_state(np.asarray(start) * np.asarray(SIZE))
    return Problem(basis=b, phik=tgt.phi_k(b), duration=duration, dt=dt, x0=x0, seed=seed)


def _home_profile(name: str):
    """The profile whose settings the checks use for dynamics model ``name``: the built-in
    canvas profile when it has parameters for the model, else the first installed profile
    that draws with it, by name (a plugin package's own profile), else None."""
    from .profile import load_profile, profile_paths

    try:
        canvas = load_profile("canvas")
        if name in canvas.dynamics or canvas.draw.dynamics == name:
            return canvas
    except ErgoframeError:
        pass
    for robot in sorted(profile_paths()):
        try:
            prof = load_profile(robot)
        except ErgoframeError:
            continue
        if prof.draw.dynamics == name:
            return prof
    return None


def _dynamics_for(name: str):
    """A dynamics model with the parameters of its home profile (see _home_profile), if any."""
    from .profile import build

    return build("dynamics", name, _home_profile(name))


def _controller_for(cls, dname: str):
    """The controller with the parameters the dynamics model's home profile gives it: a model
    that needs tuning (a cart that steers only while rolling) ships it with its profile."""
    from .profile import build

    return build("controller", cls.name, _home_profile(dname))


# -- controllers -----------------------------------------------------------------------------
def _controller_checks(name: str) -> Iterator[Check]:
    from .draw import run_controller

    cls = registry.load("controller", name)
    dyn_names = []
    for dname in registry.names("dynamics"):
        try:
            dyn = _dynamics_for(dname)
        except ErgoframeError:
            continue  # a broken dynamics plugin is not this controller's problem
        if cls.unsupported_reason(dyn) is None:
            dyn_names.append(dname)

    def reasons_are_sentences():
        for dname in registry.names("dynamics"):
            try:
                dyn = _dynamics_for(dname)
            except ErgoframeError:
                continue
            why = cls.unsupported_reason(dyn)
            assert why is None or (isinstance(why, str) and why.strip() and "\n" not in why), \
                f"unsupported_reason for {dname} must be None or a one-line reason, got {why!r}"
        assert dyn_names, f"controller {name} supports none of the installed dynamics models"

    yield Check("controller", name, "declares_support", reasons_are_sentences)

    def refuses_unsupported():
        from .draw import draw

        for dname in registry.names("dynamics"):
            try:
                dyn = _dynamics_for(dname)
            except ErgoframeError:
                continue
            if cls.unsupported_reason(dyn) is None:
                continue
            with tempfile.TemporaryDirectory() as d:
                try:
                    draw("canvas", text="N", controller=name, dynamics=dname, duration=1, out=Path(d) / "r")
                except IncompatibleError as exc:
                    assert name in str(exc) and dname in str(exc), f"the refusal must name both: {exc}"
                else:
                    raise AssertionError(f"{name} claims it cannot drive {dname}, but draw() did not refuse")
                assert not (Path(d) / "r").exists(), "a refused run left a run directory"

    yield Check("controller", name, "refuses_unsupported_dynamics", refuses_unsupported)

    for dname in dyn_names:
        cache: dict = {}

        def planned(dname=dname, cache=cache, seed=0):
            if seed not in cache:
                dyn = _dynamics_for(dname)
                prob = _letter_problem(dyn, seed=seed)
                cache[seed] = (run_controller(_controller_for(cls, dname), prob, dyn)[0], prob, dyn)
            return cache[seed]

        def shapes(planned=planned):
            plan, prob, dyn = planned()
            assert np.allclose(plan.t, prob.times), "plan.t must be the problem's sample times"
            assert plan.pen.shape == (prob.steps + 1, 2)
            assert np.allclose(plan.pen, np.array([dyn.pen(x) for x in plan.x]), atol=1e-9), \
                "plan.pen must be the dynamics' pen map of plan.x"

        def inside(planned=planned):
            plan, _, _ = planned()
            lo, hi = plan.pen.min(axis=0), plan.pen.max(axis=0)
            assert np.all(lo >= -1e-9) and np.all(hi <= np.array(SIZE) + 1e-9), \
                f"pen leaves the canvas: min {lo}, max {hi}, canvas {SIZE}"

        def limits(planned=planned):
            plan, _, dyn = planned()
            if not cls.saturates:
                return
            admissible = np.array([dyn.saturate(u) for u in plan.u])
            gap = np.abs(admissible - plan.u).max(axis=1)
            i = int(np.argmax(gap))
            assert gap[i] <= 1e-6 * (1 + np.abs(plan.u[i]).max()), \
                f"u at step {i} = {plan.u[i]} is outside the limits (nearest admissible {admissible[i]})"

        def deterministic(planned=planned, dname=dname):
            plan, prob, dyn = planned()
            again, _ = run_controller(_controller_for(cls, dname), _letter_problem(_dynamics_for(dname)), dyn)
            assert np.array_equal(plan.pen, again.pen), "two plans with the same seed differ"

        def converges(planned=planned):
            plan, prob, _ = planned()
            b = prob.basis
            early = int(round(0.1 * prob.steps))
            e_early, e_end = b.running_metric(plan.pen, prob.phik, [early, prob.steps])
            uniform = b.metric(b.phi_k(np.ones((20, 18))), prob.phik)
            assert e_end < 0.5 * e_early, f"ε at the end {e_end:.4g} is not well below ε at 10 % {e_early:.4g}"
            assert e_end < 0.2 * uniform, f"ε at the end {e_end:.4g} vs uniform ink {uniform:.4g}"

        def nan_stops(dname=dname):
            dyn = _dynamics_for(dname)
            prob = _letter_problem(dyn, duration=2.0)
            prob.phik = prob.phik.copy()
            prob.phik[1, 1] = np.nan  # a poisoned target drives the state to NaN
            try:
                run_controller(_controller_for(cls, dname), prob, dyn)
            except PlanningError as exc:
                assert "step" in str(exc), f"the error must name the step: {exc}"
            else:
                raise AssertionError("a NaN in the problem did not stop the plan")

        for label, fn in (("shapes", shapes), ("inside_canvas", inside), ("control_limits", limits),
                          ("deterministic", deterministic), ("converges", converges),
                          ("nan_stops_with_step", nan_stops)):
            yield Check("controller", name, f"{label}[{dname}]", fn)


# -- dynamics --------------------------------------------------------------------------------
def _fd(fun, z, h=1e-6):
    cols = []
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((np.asarray(fun(z + dz)) - np.asarray(fun(z - dz))) / (2 * h))
    return np.stack(cols, 1)


def _dynamics_checks(name: str) -> Iterator[Check]:
    cls = registry.load("dynamics", name)

    def sample(seed=0):
        dyn = _dynamics_for(name)
        rng = np.random.default_rng(seed)
        x = dyn.initial_state(np.array([0.08, 0.11])) + 0.3 * rng.normal(size=dyn.n)
        return dyn, x, rng.normal(size=dyn.m)

    def declared():
        dyn = cls()
        assert dyn.n == len(dyn.state_names) > 0 and dyn.m == len(dyn.input_names) > 0
        assert len(set(dyn.state_names)) == dyn.n, "state names must be unique"
        assert dyn.u_max is None or dyn.u_max > 0

    def shapes():
        dyn, x, u = sample()
        assert np.shape(dyn.f(x, u)) == (dyn.n,)
        assert np.shape(dyn.dfdx(x, u)) == (dyn.n, dyn.n)
        assert np.shape(dyn.dfdu(x, u)) == (dyn.n, dyn.m)
        assert np.shape(dyn.pen(x)) == (2,)
        assert np.shape(dyn.pen_jacobian(x)) == (2, dyn.n)

    def jacobians():
        for seed in range(3):
            dyn, x, u = sample(seed)
            for label, got, fd in (("df/dx", dyn.dfdx(x, u), _fd(lambda z: dyn.f(z, u), x)),
                                   ("df/du", dyn.dfdu(x, u), _fd(lambda z: dyn.f(x, z), u)),
                                   ("pen jacobian", dyn.pen_jacobian(x), _fd(dyn.pen, x))):
                err = float(np.abs(np.asarray(got) - fd).max())
                assert err < 1e-5 * (1 + np.abs(fd).max()), f"{label} differs from finite differences by {err:.3g}"

    def pen_map():
        dyn = _dynamics_for(name)
        x0 = dyn.initial_state(np.array([0.05, 0.12]))
        assert np.allclose(dyn.pen(x0), [0.05, 0.12]), "initial_state must put the pen where asked"
        assert np.allclose(dyn.f(x0, np.zeros(dyn.m)), 0, atol=1e-12), "initial_state must be at rest"

    def stepping():
        dyn, x, u = sample(1)
        coarse = dyn.step(x, u, 0.01)
        fine = np.array(x, dtype=float)
        for _ in range(100):  # RK4 at 1e-4 as the reference
            k1 = dyn.f(fine, u); k2 = dyn.f(fine + 5e-5 * k1, u)
            k3 = dyn.f(fine + 5e-5 * k2, u); k4 = dyn.f(fine + 1e-4 * k3, u)
            fine = fine + 1e-4 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert np.allclose(coarse, fine, atol=1e-6), "step(x, u, dt) disagrees with integrating f"

    def linear():
        dyn, x, u = sample(2)
        lm = dyn.linear_model()
        if lm is not None:
            A, B = lm
            assert np.allclose(A @ x + B @ u, dyn.f(x, u)), "linear_model() does not reproduce f"

    for label, fn in (("declared", declared), ("shapes", shapes), ("jacobians_match_fd", jacobians),
                      ("pen_map_and_rest", pen_map), ("step_integrates_f", stepping),
                      ("linear_model_consistent", linear)):
        yield Check("dynamics", name, label, fn)


# -- backends and robots ---------------------------------------------------------------------
def _robot_checks(robot: str) -> Iterator[Check]:
    """A short real run with the profile; the run directory must meet the contract.

    A backend may offer more (all optional, found by name): ``conformance_limits(run_dir)``
    lists what in the run breaks the robot's limits; ``conformance_params(kind, params)`` gives
    backend-parameter overrides for ``"unreachable"`` (a placement the robot cannot reach: the
    run must be refused before anything is written) and ``"paced"`` (streaming at the robot's
    pace: SIGTERM mid-stream must stop it safely, exit 128 + 15, no run directory)."""
    state: dict = {}

    def run():
        if "res" not in state:
            from .draw import draw
            from .profile import load_profile

            prof = load_profile(robot)
            d = _scratch_dir()
            dur = min(prof.draw.duration, 5.0)
            state["res"] = draw(robot, text="N", duration=dur, coefficients=10, out=d / "run")
        return state["res"]

    def contract():
        from .run import Run

        res = run()
        try:  # every contract file there, summary.json valid against the schema's model
            Run.open(res.out)
        except ErgoframeError as exc:
            raise AssertionError(str(exc)) from None
        head = (res.out / "trajectory.csv").read_text().split("\n", 1)[0]
        assert head.startswith("t,x,y"), f"trajectory.csv must start with t,x,y, got {head!r}"

    def recomputes():
        from .run import Run, uniform_path

        run_ = Run.open(run().out)
        s = run_.summary
        tr = run_.trajectory()
        b = Basis(s.coefficients, s.size)
        eps = b.metric(b.c_k(uniform_path(tr.t, tr.xy)), b.phi_k(run_.density()))
        assert abs(eps - s.metric_final) <= 0.03 * s.metric_final, \
            f"metric_final {s.metric_final:.5g} does not recompute ({eps:.5g})"

    yield Check("robot", robot, "writes_the_run_contract", contract)
    yield Check("robot", robot, "metric_recomputes_from_files", recomputes)

    from .profile import build, load_profile

    try:
        prof = load_profile(robot)
        backend = build("backend", prof.backend.name, prof)
    except ErgoframeError:
        return  # the run checks above report it
    limits = getattr(backend, "conformance_limits", None)
    overrides = getattr(type(backend), "conformance_params", None)
    if limits is not None:
        def within_limits():
            bad = limits(run().out)
            assert not bad, "; ".join(bad)

        yield Check("robot", robot, "stays_within_limits", within_limits)
    if overrides is not None and overrides("unreachable", backend.params) is not None:
        def refuses_unreachable():
            from .draw import draw

            d = _scratch_dir()
            try:
                draw(robot, text="N", duration=2.0, coefficients=6, out=d / "run",
                     backend_params=overrides("unreachable", backend.params))
            except PlanningError as exc:
                assert "\n" not in str(exc) and "reach" in str(exc), f"the refusal must say why in one line: {exc}"
            else:
                raise AssertionError("an unreachable placement was drawn instead of refused")
            assert not (d / "run").exists() and not any(d.iterdir()), "a refused run left files"

        yield Check("robot", robot, "refuses_what_it_cannot_reach", refuses_unreachable)
    if overrides is not None and overrides("paced", backend.params) is not None:
        def stops_on_sigterm():
            _stop_mid_stream(robot, overrides("paced", backend.params))

        yield Check("robot", robot, "stops_safely_on_sigterm", stops_on_sigterm)


_SCRATCH: list[Path] = []


def _scratch_dir() -> Path:
    """A fresh directory for one check's runs, inside one per process that is removed at exit
    (a check's run is read by the checks after it, so it cannot be removed when it returns)."""
    if not _SCRATCH:
        root = Path(tempfile.mkdtemp(prefix="ergoframe-check-"))
        atexit.register(shutil.rmtree, root, ignore_errors=True)
        _SCRATCH.append(root)
    return Path(tempfile.mkdtemp(dir=_SCRATCH[0]))


_STOP_CHILD = """
import json, sys
from ergoframe.draw import draw
from ergoframe.errors import ErgoframeError
try:
    draw(sys.argv[1], text="N", duration=10.0, coefficients=6, out=sys.argv[2], backend_params=json.loads(sys.argv[3]))
except ErgoframeError as exc:
    sys.stderr.write(f"{exc}\\n")
    sys.exit(getattr(exc, "exit_code", 1))
"""


def _catches(pid: int, sig: int) -> bool | None:
    """Whether process ``pid`` has a handler of its own for ``sig`` (/proc's SigCgt mask); None
    where the system does not say."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return None


def _stop_mid_stream(robot: str, params: dict, delays=(4.0, 8.0, 14.0), timeout: float = 120.0) -> None:
    """A drawing of 10 s paced like the robot, in a child process; SIGTERM once its stream has
    begun: as soon as the child catches SIGTERM (the stream's handlers; Linux's /proc says), or
    where that cannot be seen, ``delay`` after its run directory is being written. The backend
    must stop the stream safely: exit 128 + 15 and a one-line reason naming the stream, nothing
    left behind. A signal that came before the stream began or after it ended (SIGTERM's
    default: the child is killed) is tried again with a new child and the next delay. The
    fixed first delay was 4 s: at 2.5 s three of the five arm profiles were still planning, and
    on a loaded machine baxter_sim still needed a retry (~15 s a check instead of ~6)."""
    import json
    import signal
    import subprocess
    import sys
    import time

    err = ""
    for delay in delays:
        d = _scratch_dir()
        p = subprocess.Popen([sys.executable, "-c", _STOP_CHILD, robot, str(d / "run"), json.dumps(params)],
                             cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            t0 = time.monotonic()
            while not any(x.name.endswith(".partial") for x in d.iterdir()):
                assert p.poll() is None, f"the run ended before it was stopped: {p.communicate()[1][-500:]}"
                assert time.monotonic() - t0 < timeout, "the run never started executing"
                time.sleep(0.05)
            # Into the stream: where the OS says which signals the child catches (Linux), as soon
            # as it catches SIGTERM (the stream's handlers are in); elsewhere after ``delay``.
            while (caught := _catches(p.pid, signal.SIGTERM)) is False:
                assert p.poll() is None, f"the run ended before it was stopped: {p.communicate()[1][-500:]}"
                assert time.monotonic() - t0 < timeout, "the stream never began"
                time.sleep(0.02)
            if caught is None:
                time.sleep(delay)
            assert p.poll() is None, f"the run ended before it was stopped: {p.communicate()[1][-500:]}"
            p.send_signal(signal.SIGTERM)
            _, err = p.communicate(timeout=60)
        finally:
            p.kill()
        if p.returncode == -signal.SIGTERM:
            continue  # it came before the stream's handlers were installed
        lines = [ln for ln in err.splitlines() if "DeprecationWarning" not in ln]
        assert p.returncode == 128 + signal.SIGTERM, f"exit {p.returncode}, expected 143: {err[-500:]}"
        assert len(lines) == 1 and "stopped by SIGTERM" in lines[0] and "stream" in lines[0], err[-1000:]
        assert not (d / "run").exists(), "a stopped run left a run directory"
        return
    raise AssertionError(f"SIGTERM never reached the stream (it came before it began each time){err[-300:]}")


def _backend_checks(name: str) -> Iterator[Check]:
    from .profile import load_profile, profile_paths

    cls = registry.load("backend", name)

    def declared_flags():
        fields = cls.Params.model_fields
        names = tuple(getattr(cls, "cli_params", ()))
        unknown = [n for n in names if n not in fields]
        assert not unknown, f"cli_params names {unknown}, which are not fields of {cls.Params.__name__}"

    yield Check("backend", name, "cli_params_are_params", declared_flags)
    if getattr(cls, "alias_of", None):
        return  # a deprecated name: its profiles moved to the backend it stands for, checked there
    profiles = []
    for robot, (path, _) in profile_paths().items():
        try:
            if load_profile(path).backend.name == name:
                profiles.append(robot)
        except ErgoframeError:
            continue
    if not profiles:
        def no_profile():
            raise AssertionError(f"no installed robot profile uses backend '{name}'; ship one to check it")

        yield Check("backend", name, "has_a_profile", no_profile)
    for robot in profiles:  # every profile: each is a different robot (another arm, another dialect)
        for c in _robot_checks(robot):
            yield Check("backend", name, f"{c.name}[{robot}]", c.fn)


def checks(kind: str, name: str) -> list[Check]:
    """All checks for one plugin (kind: controller, dynamics, backend or robot)."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if kind == "robot":
        from .profile import load_profile

        load_profile(name)  # unknown (a usage error, exit 2) or invalid fails here, with its message
        return list(_robot_checks(name))
    registry.load(kind, name)  # unknown or broken fails here, with its message
    return list({"controller": _controller_checks, "dynamics": _dynamics_checks,
                 "backend": _backend_checks}[kind](name))


def run_checks(kind: str, name: str) -> list[tuple[Check, str | None]]:
    """Run every check; returns (check, None) for a pass or (check, message) for a failure."""
    out = []
    for c in checks(kind, name):
        try:
            c()
        except AssertionError as exc:
            out.append((c, str(exc) or "assertion failed"))
        except ErgoframeError as exc:
            out.append((c, f"{type(exc).__name__}: {exc}"))
        else:
            out.append((c, None))
    return out


def parametrize_checks(kind: str, name: str):
    """A pytest decorator: one test per check, with readable ids."""
    import pytest

    cs = checks(kind, name)
    return pytest.mark.parametrize("check", cs, ids=[c.id for c in cs])
