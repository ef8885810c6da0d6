"""Where one IPOPT iteration's time goes on this host's CPU, under several thread-pool settings.

    python -m foci_ros.tools.bench_host [--json FILE] [--devices cpu cuda] [--n 10000] [--repeats 5]

Each variant runs in a fresh process (thread pools are sized when a library loads, so only a new
process shows a setting's whole effect). A variant plans the size sweep's fixed query
(:func:`foci_ros.tools.bench_inputs.pillar_field`, N ~ ``--n``, (-9, 0) -> (9, 0)) once to warm
up, then ``--repeats`` times, and reports for the median solve, per IPOPT iteration: the whole
solve, the overlap kernel (``OverlapField.evaluate``), the Python callbacks around it, CasADi's
objective / gradient and constraint / Jacobian evaluations (its ``t_wall_nlp_*`` stats), the
iteration callback, and IPOPT itself (the rest), of which MUMPS (IPOPT's ``LinearSystem*``
timers); with the process CPU time of the solve, context switches, page faults and the thread
pools loaded (:mod:`foci_ros.threads`). Each variant also times a few micro-benchmarks: a Python
loop, a syscall, a small numpy product, a CasADi SX call from Python and inside CasADi, a thread
start, a fresh page.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

#: (label, extra environment, child arguments); run on the first device, the ones marked
#: ``all_devices`` on every device
VARIANTS: tuple[tuple[str, dict, list, bool], ...] = (
    ("pools as the libraries size them (cpu_threads 0)", {}, ["--cpu-threads", "0"], True),
    ("package default (cpu_threads 1)", {}, [], True),
    ("env OPENBLAS/OMP_NUM_THREADS=1, cpu_threads 0",
     {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}, ["--cpu-threads", "0"], False),
    ("cpu_threads 4", {}, ["--cpu-threads", "4"], False),
    ("cpu_threads 0, pinned to one core", {}, ["--cpu-threads", "0", "--pin"], False),
    ("cpu_threads 1, pinned to one core", {}, ["--pin"], False),
    ("cpu_threads 1, NLP split into one-output SX functions (experiment)", {}, ["--split"], False),
)


# ----------------------------------------------------------------------------- child
def _best(fn: Callable[[], float], repeats: int = 5) -> float:
    return min(fn() for _ in range(repeats))


def micro_benchmarks() -> dict[str, float]:
    """Small timings of this CPU and OS (minimum of 5 each)."""
    import threading

    import casadi as ca
    import numpy as np

    out: dict[str, float] = {}

    def py_loop():
        t = time.perf_counter()
        x = 0
        for i in range(200_000):
            x += i * i
        return (time.perf_counter() - t) / 200_000 * 1e9
    out["python_loop_ns"] = _best(py_loop)

    def syscall():
        t = time.perf_counter()
        for _ in range(20_000):
            os.getppid()
        return (time.perf_counter() - t) / 20_000 * 1e9
    out["syscall_ns"] = _best(syscall)

    def clock():
        t = time.perf_counter()
        for _ in range(20_000):
            time.process_time()
        return (time.perf_counter() - t) / 20_000 * 1e9
    out["process_time_call_ns"] = _best(clock)

    a, b = np.random.default_rng(0).random((96, 36)), np.random.default_rng(1).random((36, 4))

    def small_np():
        t = time.perf_counter()
        for _ in range(10_000):
            a @ b
        return (time.perf_counter() - t) / 10_000 * 1e6
    out["numpy_96x36x4_us"] = _best(small_np)

    big = np.random.default_rng(2).random((400, 400))

    def gemm():
        t, c = time.perf_counter(), time.process_time()
        for _ in range(10):
            big @ big
        return (time.perf_counter() - t) / 10 * 1e3, (time.process_time() - c) / 10 * 1e3
    runs = [gemm() for _ in range(5)]
    wall, cpu = min(runs)
    out["numpy_gemm400_ms"], out["numpy_gemm400_cpu_ms"] = wall, cpu

    x = ca.SX.sym("x", 64)
    expr = x
    for _ in range(8):
        expr = ca.sin(expr) * x + expr * expr
    f = ca.Function("f", [x], [ca.sum1(expr)])
    ops = f.n_instructions()
    xin = np.linspace(0, 1, 64)

    def sx_call():
        t = time.perf_counter()
        for _ in range(2_000):
            f(xin)
        return (time.perf_counter() - t) / 2_000 * 1e6
    out["casadi_sx_python_call_us"] = _best(sx_call)
    fm = f.map(2_000)
    xm = np.tile(xin[:, None], (1, 2_000))

    def sx_vm():
        t = time.perf_counter()
        fm(xm)
        return (time.perf_counter() - t) / (2_000 * ops) * 1e9
    out["casadi_sx_vm_ns_per_instruction"] = _best(sx_vm)

    def thread_start():
        t = time.perf_counter()
        for _ in range(100):
            th = threading.Thread(target=lambda: None)
            th.start()
            th.join()
        return (time.perf_counter() - t) / 100 * 1e6
    out["thread_start_join_us"] = _best(thread_start)

    def fresh_pages():
        t = time.perf_counter()
        arr = np.ones(2**22)  # 32 MiB, touched once
        dt = time.perf_counter() - t
        return dt / (arr.nbytes / 4096) * 1e6
    out["fresh_page_us"] = _best(fresh_pages)
    return out


def cpu_info() -> dict[str, Any]:
    """Model, mean current MHz (/proc/cpuinfo), usable cores, clock source."""
    info: dict[str, Any] = {"cores": os.cpu_count(), "usable_cores": len(os.sched_getaffinity(0))}
    try:
        mhz = [float(l.split(":")[1]) for l in Path("/proc/cpuinfo").read_text().splitlines()
               if l.startswith("cpu MHz")]
        info["mhz_mean"] = sum(mhz) / len(mhz) if mhz else None
        models = [l.split(":", 1)[1].strip() for l in Path("/proc/cpuinfo").read_text().splitlines()
                  if l.startswith("model name")]
        info["model"] = models[0] if models else None
    except OSError:
        pass
    try:
        info["clocksource"] = Path("/sys/devices/system/clocksource/clocksource0/current_clocksource"
                                   ).read_text().strip()
    except OSError:
        info["clocksource"] = None
    return info


def other_threads_cpu_s() -> float:
    """CPU seconds of every thread of this process but the calling one (/proc/self/task): BLAS
    or OpenMP workers that run (or spin) while the planner thread solves. Threads that have
    exited meanwhile are not counted (pool workers live as long as the process)."""
    me, tck, total = threading_native_id(), os.sysconf("SC_CLK_TCK"), 0.0
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == me:
            continue
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        total += (int(fields[11]) + int(fields[12])) / tck
    return total


def threading_native_id() -> int:
    import threading
    return threading.get_native_id()


def _timed(cls, box: dict, key: str) -> None:
    """Wrap ``cls.eval`` to add its wall time to ``box[key]``."""
    orig = cls.eval

    def eval_(self, arg):
        t = time.perf_counter()
        try:
            return orig(self, arg)
        finally:
            box[key] += time.perf_counter() - t
    cls.eval = eval_


def use_split_nlp() -> None:
    """Experiment: build the NLP from one-output SX functions (constraints; samples; jerk + goal)
    instead of one four-output SX function, so that CasADi's constraint Jacobian and objective
    gradient differentiate only what they need. Same NLP, same iterates; patches
    :class:`foci_ros.optimizer.TrajectoryOptimizer` in this process only."""
    import casadi as ca
    import numpy as np

    from .. import optimizer as O
    from ..callbacks import CollisionCallback, StopCallback
    original = O.TrajectoryOptimizer._build

    def build(self, shape):
        box: dict = {}
        real = ca.nlpsol

        def spy(name, plugin, nlp, opts=None, *rest):  # the original build's IPOPT options
            box["opts"] = dict(opts or {})
            return real(name, plugin, nlp, opts, *rest)
        ca.nlpsol = spy
        try:
            _, _, _, lbg, ubg, layout = original(self, shape)
        finally:
            ca.nlpsol = real
        t0 = time.perf_counter()
        h, k = shape.n_control, shape.n_samples
        qs, ps = ca.SX.sym("Q", h, 4), ca.SX.sym("p", O.N_PARAMS)
        xs, js, gs, g_s, _, _, _ = self._expressions(ca.SX, shape, qs, ps)
        q, p = ca.MX.sym("Q", h, 4), ca.MX.sym("p", O.N_PARAMS)
        samples = ca.Function("samples", [qs], [xs])
        smooth = ca.Function("smooth", [qs, ps], [ps[18] * js + ps[19] * gs])
        cons = ca.Function("constraints", [qs, ps], [g_s])
        cb = CollisionCallback("overlap", self.overlap, k,
                               gauss_newton=self.config.ipopt.hessian_approximation == "exact")
        collision = cb(samples(q))
        g_all = cons(q, p)
        opts = box["opts"]
        stop = StopCallback("stop", 4 * h, g_all.numel(), p.numel(), lambda: self.should_stop())
        opts["iteration_callback"] = stop
        solver = real("foci", "ipopt", {"x": ca.vec(q), "p": p, "f": p[17] * collision + smooth(q, p),
                                        "g": g_all}, opts)
        jt, gt = ca.Function("jg", [qs, ps], [js, gs])(q, p)
        terms = ca.Function("terms", [ca.vec(q), p], [collision, jt, gt])
        self.build_time_s += time.perf_counter() - t0
        return solver, (cb, stop), terms, np.asarray(lbg), np.asarray(ubg), layout
    O.TrajectoryOptimizer._build = build


def profile_fixed_query(device: str, n: int, repeats: int, cpu_threads: int,
                        config_path: str | None = None, scene: str = "") -> dict[str, Any]:
    """Plan the fixed query (or a built-in ``scene``'s default one) ``repeats`` times after a
    warm-up; the median solve's breakdown."""
    from .. import threads
    from ..callbacks import CollisionCallback, CollisionJacobian, StopCallback
    from ..planner import Planner
    from .bench_common import default_config
    from .bench_profile import capture_fd_stdout, ipopt_timing_solvers, parse_ipopt_timing
    from .bench_inputs import pillar_field

    box = {"objective_cb": 0.0, "jacobian_cb": 0.0, "iteration_cb": 0.0}
    _timed(CollisionCallback, box, "objective_cb")
    _timed(CollisionJacobian, box, "jacobian_cb")
    _timed(StopCallback, box, "iteration_cb")
    if scene:
        from .. import scenes
        fs = scenes.build(scene, seed=0)
    else:
        fs = pillar_field(n)
    cfg = default_config(device, config_path, overrides={"planning.cpu_threads": int(cpu_threads)})
    rows = []
    with ipopt_timing_solvers() as solvers:
        planner = Planner(fs.scene, cfg)
        with capture_fd_stdout():
            planner.plan(fs.start, fs.goal)
        pools_after_build = [vars(p) for p in threads.pools()]
        opt = planner.optimizer
        inner = opt.solve
        last: dict[str, Any] = {}

        def solve(*a, **k):
            for key in box:
                box[key] = 0.0
            ov0 = planner.overlap.stats.time_s
            o0 = other_threads_cpu_s()
            r0, c0 = resource.getrusage(resource.RUSAGE_SELF), time.process_time()
            res = inner(*a, **k)
            c1, r1 = time.process_time(), resource.getrusage(resource.RUSAGE_SELF)
            last["others"] = other_threads_cpu_s() - o0
            last.update(res=res, cpu=c1 - c0, kernel=planner.overlap.stats.time_s - ov0, cb=dict(box),
                        minflt=r1.ru_minflt - r0.ru_minflt, nvcsw=r1.ru_nvcsw - r0.ru_nvcsw,
                        nivcsw=r1.ru_nivcsw - r0.ru_nivcsw, threads=threads.process_threads())
            return res
        opt.solve = solve
        for _ in range(max(1, repeats)):
            with capture_fd_stdout() as out:
                planner.plan(fs.start, fs.goal)
            st = solvers[-1].stats()
            tm = parse_ipopt_timing(out[0] if out else "")
            res = last["res"]
            its = max(int(res.iterations), 1)
            wall = res.solve_time_s
            f = float(st.get("t_wall_nlp_f", 0.0)) + float(st.get("t_wall_nlp_grad_f", 0.0))
            g = float(st.get("t_wall_nlp_g", 0.0)) + float(st.get("t_wall_nlp_jac_g", 0.0))
            itcb = float(st.get("t_wall_callback_fun", 0.0))
            cbs = last["cb"]["objective_cb"] + last["cb"]["jacobian_cb"]
            mumps = sum(tm.get(k, {}).get("wall", 0.0) for k in
                        ("LinearSystemFactorization", "LinearSystemBackSolve",
                         "LinearSystemSymbolicFactorization", "LinearSystemStructureConverter"))
            parts = {
                "solve": wall, "overlap_kernel": last["kernel"],
                "python_callbacks": max(cbs - last["kernel"], 0.0) + last["cb"]["iteration_cb"],
                "casadi_objective_gradient": max(f - cbs, 0.0),
                "casadi_constraints_jacobian": g,
                "ipopt_own": max(wall - f - g - itcb, 0.0), "ipopt_mumps": mumps,
            }
            rows.append({"iterations": its, "per_iter_ms": {k: v / its * 1e3 for k, v in parts.items()},
                         "total_ms": {k: v * 1e3 for k, v in parts.items()},
                         "cpu_over_wall": last["cpu"] / wall if wall > 0 else None,
                         "other_threads_cpu_ms": last["others"] * 1e3,
                         "minflt": last["minflt"], "nvcsw": last["nvcsw"], "nivcsw": last["nivcsw"],
                         "threads": last["threads"], "status": res.status,
                         "n_calls": {k: st.get(k) for k in st if k.startswith("n_call_")},
                         "casadi_ms": {k: float(v) * 1e3 for k, v in st.items() if k.startswith("t_wall_")},
                         "ipopt_timing_wall_ms": {k: v["wall"] * 1e3 for k, v in tm.items()}})
    rows.sort(key=lambda r: r["per_iter_ms"]["solve"])
    med = rows[len(rows) // 2]
    # the same plans as the size sweep times them: no IPOPT timing statistics or output
    plain = Planner(fs.scene, cfg)
    plain.plan(fs.start, fs.goal)
    per_iter = sorted(r.solve_time_s / max(r.ipopt_iterations, 1)
                      for r in (plain.plan(fs.start, fs.goal) for _ in range(max(1, repeats))))
    return {"device": device, "n_gaussians": len(planner.scene), "median": med,
            "per_iter_solve_ms_all": [r["per_iter_ms"]["solve"] for r in rows],
            "plain_solve_per_iter_ms": per_iter[len(per_iter) // 2] * 1e3,
            "pools_after_build": pools_after_build}


def child(args: argparse.Namespace) -> dict[str, Any]:
    """One variant in this process: pools, micro-benchmarks, the fixed query's profile."""
    if args.pin:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    if args.split:
        use_split_nlp()
    from .. import threads
    import numpy  # noqa: F401 - load numpy's OpenBLAS before counting threads
    rec: dict[str, Any] = {"cpu": cpu_info(), "threads_after_numpy": threads.process_threads(),
                           "env": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
                           "cpu_threads": args.cpu_threads, "pinned": bool(args.pin),
                           "split_nlp": bool(args.split)}
    rec["profile"] = profile_fixed_query(args.device, args.n, args.repeats, args.cpu_threads, args.config,
                                         args.scene)
    rec["micro"] = micro_benchmarks()
    rec["pools_end"] = [vars(p) for p in threads.pools()]
    rec["threads_end"] = threads.process_threads()
    return rec


# ----------------------------------------------------------------------------- parent
PARTS = ("solve", "overlap_kernel", "python_callbacks", "casadi_objective_gradient",
         "casadi_constraints_jacobian", "ipopt_own", "ipopt_mumps")


def format_table(records: list[dict]) -> str:
    """Markdown: one row per variant, per-iteration ms of each part, CPU / wall, pools."""
    head = ("| variant | device | it | plain solve / it | " + " | ".join(PARTS) + " | CPU/wall | other threads' CPU ms | ctx sw (vol/invol) | threads | "
            "python loop ns | SX VM ns/instr | SX call us | gemm400 ms (CPU ms) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        if "error" in r:
            lines.append(f"| {r['label']} | {r.get('device')} | failed: {r['error'][:80]} |")
            continue
        m = r["profile"]["median"]
        pi = m["per_iter_ms"]
        mi = r["micro"]
        lines.append(f"| {r['label']} | {r['profile']['device']} | {m['iterations']} | "
                     f"{r['profile']['plain_solve_per_iter_ms']:.2f} | "
                     + " | ".join(f"{pi[k]:.2f}" for k in PARTS)
                     + f" | {m['cpu_over_wall']:.2f} | {m['other_threads_cpu_ms']:.0f} | {m['nvcsw']}/{m['nivcsw']} | {m['threads']} | "
                     f"{mi['python_loop_ns']:.0f} | {mi['casadi_sx_vm_ns_per_instruction']:.2f} | "
                     f"{mi['casadi_sx_python_call_us']:.1f} | {mi['numpy_gemm400_ms']:.2f} "
                     f"({mi['numpy_gemm400_cpu_ms']:.2f}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m foci_ros.tools.bench_host", description=__doc__.split("\n")[0])
    ap.add_argument("--json", help="write the variant records here")
    ap.add_argument("--devices", nargs="+", default=["cpu"], help="Warp devices (first: every variant)")
    ap.add_argument("--n", type=int, default=10_000, help="pillar field size (the size sweep's first N)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scene", default="", help="a built-in scene's default query instead of the fixed one")
    ap.add_argument("--config", help="planner parameter YAML (default: config/planner.yaml)")
    ap.add_argument("--variants", default=None, help="comma list of variant indices (default: all)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--device", default="cpu", help=argparse.SUPPRESS)
    ap.add_argument("--cpu-threads", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--pin", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--split", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print("BENCH_HOST_JSON " + json.dumps(child(args)))
        return 0
    chosen = (range(len(VARIANTS)) if args.variants is None
              else [int(v) for v in args.variants.split(",") if v.strip()])
    records = []
    for di, dev in enumerate(args.devices):
        for i in chosen:
            label, env, extra, every = VARIANTS[i]
            if di > 0 and not every:
                continue
            cmd = [sys.executable, "-m", "foci_ros.tools.bench_host", "--child", "--device", dev,
                   "--n", str(args.n), "--repeats", str(args.repeats), *extra,
                   *(["--config", args.config] if args.config else []),
                   *(["--scene", args.scene] if args.scene else [])]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)
            line = [l for l in proc.stdout.splitlines() if l.startswith("BENCH_HOST_JSON ")]
            if proc.returncode != 0 or not line:
                rec = {"label": label, "device": dev, "error": (proc.stderr or proc.stdout)[-2000:]}
            else:
                rec = {"label": label, **json.loads(line[-1].split(" ", 1)[1])}
            rec["wall_s"] = time.perf_counter() - t0
            records.append(rec)
            if args.json:  # after every variant: a run cut short keeps what it measured
                Path(args.json).write_text(json.dumps(records, indent=1))
            print(f"bench_host: {label} on {dev}: "
                  + ("failed" if "error" in rec else
                     f"{rec['profile']['median']['per_iter_ms']['solve']:.2f} ms / iteration")
                  + f" ({rec['wall_s']:.0f} s)", flush=True)
    if records and "error" not in records[0]:
        print(f"bench_host: CPU {records[0]['cpu']}")
    print(format_table(records))
    if args.json:
        Path(args.json).write_text(json.dumps(records, indent=1))
    return 0 if all("error" not in r for r in records) else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
