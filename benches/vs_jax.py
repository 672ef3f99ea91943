"""loopgan's CPU backend against JAX/XLA on the CPU, side by side in one run (issue 7).

For each batch size, runs `loopgan bench --backend cpu` (the real training step, the
kernels and the sgemm reference) and then `benches/jax_step.py` (the same step in JAX,
jit-compiled), one after the other on the same machine, and prints seconds per step and
the ratio. Numpy's sgemm (OpenBLAS) at 1024³ is timed in the same run as the BLAS-class
reference (before and after), and the step's effective rate (the GFLOP its convolutions
and linear layers declare, over its seconds) is printed as a fraction of the best sgemm of
the run, numpy's or loopgan's, with loopgan's split of it: the GEMM calls' share of the
step's thread time and their rate against loopgan's own sgemm, and the median of the bench's
paired steps, each against the sgemm timed right after it (readings the run's best also
counts). It also names the CPU and loopgan's sgemm path. The machines are shared and noisy:
quote the ratios, the load (`uptime`) printed first, and the hypervisor's steal over the
whole comparison (from /proc/stat, printed last; loopgan's own run also reports it).

    cargo build --release
    python3 benches/vs_jax.py [--batch 16 64] [--reps 3] [--jax-steps 2] [--rounds 1] [--json FILE]

With --rounds N the pair (loopgan, then JAX) runs N times per batch size, alternating, and
the summary gives each round's ratio and their median: a host that slows down for a minute
then moves both sides of a round, not one side of the only comparison.

Needs python3 with jax and numpy; not part of the test suite.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def numpy_sgemm(n=1024, reps=10):
    a = np.random.rand(n, n).astype(np.float32)
    b = np.random.rand(n, n).astype(np.float32)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * n**3 / sorted(times)[len(times) // 2] / 1e9


def steal_ticks():
    """(steal, total) clock ticks of /proc/stat's all-CPU line, or None off Linux."""
    try:
        with open("/proc/stat") as f:
            fields = next(l for l in f if l.split()[:1] == ["cpu"]).split()[1:9]
    except (OSError, StopIteration):
        return None
    v = [int(x) for x in fields]
    return v[7], sum(v)


def run_json(cmd, path):
    print("+", " ".join(cmd), file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    with open(path) as f:
        return json.load(f)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--reps", type=int, default=3, help="loopgan bench --reps")
    ap.add_argument("--jax-steps", type=int, default=2, help="timed JAX steps (median)")
    ap.add_argument("--rounds", type=int, default=1, help="loopgan/JAX pairs per batch size, alternated")
    ap.add_argument("--loopgan", default=os.path.join(ROOT, "target", "release", "loopgan"))
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    if args.rounds < 1:
        sys.exit("--rounds must be at least 1")
    tmp = tempfile.mkdtemp()
    rows = []
    print(f"load: {os.getloadavg()[0]:.2f} (1-minute average, {os.cpu_count()} CPUs)", flush=True)
    steal_start = steal_ticks()
    blas = numpy_sgemm()
    print(f"numpy/OpenBLAS sgemm 1024^3: {blas:.1f} GFLOP/s", flush=True)
    for b, rnd in ((b, rnd) for b in args.batch for rnd in range(args.rounds)):
        ours = run_json(
            [args.loopgan, "bench", "--backend", "cpu", "--batch", str(b), "--reps", str(args.reps),
             "--json", os.path.join(tmp, f"ours{b}.json")],
            os.path.join(tmp, f"ours{b}.json"),
        )["runs"][0]
        jax = run_json(
            [sys.executable, os.path.join(HERE, "jax_step.py"), "--batch", str(b), "--steps", str(args.jax_steps),
             "--json", os.path.join(tmp, f"jax{b}.json")],
            os.path.join(tmp, f"jax{b}.json"),
        )["runs"][0]
        convs = [k for k in ours["kernels"] if k["name"].startswith("conv")]
        flops = sum(k["gflops"] * k["ms"] for k in convs) / 1e3  # GFLOP over all conv kernels
        conv_rate = flops / (sum(k["ms"] for k in convs) / 1e3)
        sgemm = next(k["gflops"] for k in ours["kernels"] if k["name"] == "sgemm")
        cpu = ours.get("cpu") or {}
        step = ours["train_step"]
        best = max(blas, sgemm)
        rows.append({
            "batch": b,
            "round": rnd,
            "loopgan_seconds_per_step": ours["train_step"]["seconds_per_step"],
            "jax_seconds_per_step": jax["seconds_per_step"],
            "speedup": jax["seconds_per_step"] / ours["train_step"]["seconds_per_step"],
            "loopgan_conv_gflops": conv_rate,
            "loopgan_sgemm_gflops": sgemm,
            "numpy_sgemm_gflops": blas,
            "jax_compile_s": jax["compile_s"],
            "cpu_model": cpu.get("model"),
            "loopgan_sgemm_isa": cpu.get("sgemm_isa"),
            "loopgan_gflop_per_step": step.get("gflop_per_step"),
            "loopgan_effective_gflops": step.get("effective_gflops"),
            "effective_fraction_of_best_sgemm": step.get("effective_gflops", 0.0) / best,
            "loopgan_gemm_thread_share": (step.get("gemm") or {}).get("thread_share"),
            "loopgan_gemm_fraction_of_its_sgemm": cpu.get("gemm_fraction_of_sgemm"),
            # each timed step against sgemm 1024^3 timed right after it (loopgan bench's "paired")
            "loopgan_paired_sgemm_gflops": (step.get("paired") or {}).get("sgemm_gflops") or [],
            "loopgan_paired_median_fraction": (step.get("paired") or {}).get("median_fraction"),
            "loopgan_machine": ours.get("machine"),
        })
        r = rows[-1]
        which = f" round {rnd + 1}" if args.rounds > 1 else ""
        print(
            f"batch {b}{which}: loopgan {r['loopgan_seconds_per_step']:.3f} s/step, JAX {r['jax_seconds_per_step']:.3f} "
            f"s/step -> {r['speedup']:.2f}x; loopgan conv kernels {conv_rate:.1f} GFLOP/s "
            f"({conv_rate / blas:.0%} of numpy's sgemm), loopgan sgemm {sgemm:.1f} ({cpu.get('sgemm_isa')})",
            flush=True,
        )
        print(
            f"batch {b}: the step is {r['loopgan_gflop_per_step']:.1f} GFLOP, effective "
            f"{r['loopgan_effective_gflops']:.1f} GFLOP/s = {r['effective_fraction_of_best_sgemm']:.0%} of the best "
            f"sgemm 1024^3 so far ({best:.1f} GFLOP/s: numpy {blas:.1f}, loopgan {sgemm:.1f}); "
            f"CPU {cpu.get('model')}",
            flush=True,
        )
    blas_after = numpy_sgemm()
    print(f"numpy sgemm 1024^3 after: {blas_after:.1f} GFLOP/s")
    # the judge: the best sgemm 1024^3 seen anywhere in this run, numpy's before and after
    # and loopgan's own (its bench times it before its step, after each paired step and
    # after its kernels)
    best_run = max([blas, blas_after] + [r["loopgan_sgemm_gflops"] for r in rows]
                   + [g for r in rows for g in r["loopgan_paired_sgemm_gflops"]])
    for r in rows:
        r["effective_fraction_of_best_sgemm_of_run"] = (r["loopgan_effective_gflops"] or 0.0) / best_run
        share, eff = r["loopgan_gemm_thread_share"], r["loopgan_gemm_fraction_of_its_sgemm"]
        split = f"; GEMM {share:.0%} of the step's thread time at {eff:.0%} of loopgan's sgemm rate" if share and eff else ""
        paired = r["loopgan_paired_median_fraction"]
        if paired:
            split += f"; paired with the sgemm timed right after each step: median {paired:.0%}"
        which = f" round {r['round'] + 1}" if args.rounds > 1 else ""
        print(
            f"summary batch {r['batch']}{which}: {r['speedup']:.2f}x JAX; effective {r['loopgan_effective_gflops']:.1f} GFLOP/s = "
            f"{r['effective_fraction_of_best_sgemm_of_run']:.0%} of the run's best sgemm ({best_run:.1f} GFLOP/s){split}"
        )
    if args.rounds > 1:
        for b in args.batch:
            mine = [r for r in rows if r["batch"] == b]
            ratio = statistics.median(r["speedup"] for r in mine)
            fraction = statistics.median(r["effective_fraction_of_best_sgemm_of_run"] for r in mine)
            each = ", ".join(f"{r['speedup']:.2f}" for r in mine)
            each_fraction = ", ".join(f"{r['effective_fraction_of_best_sgemm_of_run']:.0%}" for r in mine)
            print(
                f"rounds batch {b}: {args.rounds} pairs, ratios {each} (median {ratio:.2f}x JAX); "
                f"the step at {each_fraction} of the run's best sgemm (median {fraction:.0%})"
            )
    steal_end = steal_ticks()
    steal = None
    if steal_start and steal_end and steal_end[1] > steal_start[1]:
        steal = (steal_end[0] - steal_start[0]) / (steal_end[1] - steal_start[1])
        print(f"machine: the hypervisor took {steal:.1%} of the CPUs' time (steal) over the whole comparison")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"numpy_sgemm_gflops_after": blas_after, "best_sgemm_gflops_of_run": best_run,
                       "steal_fraction": steal, "rows": rows}, f,
                      indent=2)


if __name__ == "__main__":
    main()
