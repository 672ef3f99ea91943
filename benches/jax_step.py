"""Time one paper-size loopgan training step in JAX/XLA on the CPU (the baseline `loopgan bench` is compared with).

What it measures: one full DiscoGAN training step of the paper's recipe, with the layers
and the model of data/gan_step/make_gan_step.py (the reference loopgan's gradients are
checked against), in float32 under a single jax.jit:

- the forward of both generators (g_ab(a), g_ba(g_ab(a)), g_ba(b), g_ab(g_ba(b))) and of
  both discriminators (d_b(fake_b), d_a(fake_a), d_a(a), d_b(b)), each discriminator call
  its own batch, batch norm in training mode with batch statistics (also inside the G
  loss) and the running statistics updated (momentum 0.1, unbiased variance);
- G loss = BCE(d_b(fake_b), 1) + BCE(d_a(fake_a), 1) + λ·(MSE(rec_a, a) + MSE(rec_b, b)),
  λ = 1; D loss = BCE(d_a(a), 1) + BCE(d_a(fake_a), 0) + BCE(d_b(b), 1) + BCE(d_b(fake_b), 0)
  with the fakes detached (stop_gradient); BCE the stable logits form;
- the gradients of G loss for the generators and of D loss for the discriminators, taken
  at the same parameters, and one Adam update of every parameter (lr 2e-4, β 0.5/0.999,
  ε 1e-8, bias-corrected), all simultaneously.

The batch is fixed random data in [−1, 1] kept on the device: no data loading is timed.
For each batch size it reports the compile time (lower + compile, separately), runs one
warm-up step, then reports the median of --steps timed steps (block_until_ready before the
clock stops) and images/s (batch / seconds per step), plus XLA's own FLOP count of the
compiled step when available.

Run it side by side with our CPU backend, in one session, one after the other, and
compare the ratio: the machines are shared and noisy and their CPUs differ, so only
figures measured in the same run on the same CPU compare:

    cargo run --release -- bench --backend cpu --batch 16 --json ours.json
    python3 benches/jax_step.py --batch 16 --json jax.json

Paper size is the default (3×64×64, base channels 64, feature dim 512, batch 16 and 64).
Quick sanity run at a tiny size, printing the loss terms of every step:

    python3 benches/jax_step.py --base 8 --batch 2 --size 32 --steps 20 --verbose

Needs only python3 with jax and numpy. JAX is forced onto the CPU (JAX_PLATFORMS=cpu,
unless already set). XLA uses every core of the machine by default. This script is a
benchmark, not part of the test suite; nothing runs it automatically.
"""

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

# The layers and the model are the gradient reference's, so the benchmark times the model
# that loopgan's gradients are checked against; from there too: batch-norm momentum 0.1 and
# the cycle weight λ = 1 (batch-norm ε 1e-5 and the leaky ReLU's slope 0.2 act inside the model)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "data", "gan_step"))
from make_gan_step import CYCLE_WEIGHT, MOMENTUM, bce_with_logits, discriminator, generator, mse  # noqa: E402

LR, BETA1, BETA2, ADAM_EPS = 2e-4, 0.5, 0.999, 1e-8
DTYPE = jnp.float32
# The model's convolutions and products at XLA's default precision, as a JAX user would
# run them (the reference's HIGHEST is for its float64 gradients)
PRECISION = None

LOSS_TERMS = ["g_adv_ab", "g_adv_ba", "cycle_a", "cycle_b", "g_total", "d_a", "d_b", "d_total"]


# ---------------------------------------------------------------------------
# Initial parameters
# ---------------------------------------------------------------------------


def init_params(key, channels, size, base, feature_dim):
    """DCGAN init (src/nn/init.rs's distributions, not its draws): conv N(0, 0.02), BN γ
    N(1, 0.02) β 0, linear N(0, 0.02), biases 0. Trainable parameters and the batch-norm
    running statistics, apart."""
    w = base
    params, running = {}, {}
    shapes = {}
    for net in ["g_ab", "g_ba", "d_a", "d_b"]:
        enc = [(w, channels), (2 * w, w), (4 * w, 2 * w), (8 * w, 4 * w)]  # [out, in]
        for i, (co, ci) in enumerate(enc, 1):
            shapes[f"{net}.enc{i}.conv.weight"] = ("normal0", (co, ci, 4, 4))
            if i > 1:
                shapes[f"{net}.enc{i}.bn"] = ("bn", co)
        if net.startswith("g_"):
            dec = [(8 * w, 4 * w), (4 * w, 2 * w), (2 * w, w), (w, channels)]  # [in, out]
            for i, (ci, co) in enumerate(dec, 1):
                shapes[f"{net}.dec{i}.conv.weight"] = ("normal0", (ci, co, 4, 4))
                if i < 4:
                    shapes[f"{net}.dec{i}.bn"] = ("bn", co)
            shapes[f"{net}.dec4.conv.bias"] = ("zeros", (channels,))
        else:
            flat = 8 * w * (size // 16) * (size // 16)
            shapes[f"{net}.fc1.weight"] = ("normal0", (feature_dim, flat))
            shapes[f"{net}.fc1.bias"] = ("zeros", (feature_dim,))
            shapes[f"{net}.fc2.weight"] = ("normal0", (1, feature_dim))
            shapes[f"{net}.fc2.bias"] = ("zeros", (1,))
    for name in sorted(shapes):
        kind, shape = shapes[name]
        key, sub = jax.random.split(key)
        if kind == "normal0":
            params[name] = 0.02 * jax.random.normal(sub, shape, DTYPE)
        elif kind == "zeros":
            params[name] = jnp.zeros(shape, DTYPE)
        else:  # bn
            params[f"{name}.weight"] = 1.0 + 0.02 * jax.random.normal(sub, (shape,), DTYPE)
            params[f"{name}.bias"] = jnp.zeros((shape,), DTYPE)
            running[f"{name}.running_mean"] = jnp.zeros((shape,), DTYPE)
            running[f"{name}.running_var"] = jnp.ones((shape,), DTYPE)
    return params, running


# ---------------------------------------------------------------------------
# One training step: both losses at the same parameters, then one simultaneous update
# ---------------------------------------------------------------------------


def step_objective(params, a, b):
    """A scalar whose gradient is ∂(G loss)/∂(generator params) on the generators and
    ∂(D loss)/∂(discriminator params) on the discriminators:
    G loss(g, stop_gradient(d)) + D loss(d, stop_gradient(fakes)). Both halves see the
    same forward values, so XLA computes each discriminator call on the fakes once (CSE);
    the backward then takes its input gradient for G and its weight gradient for D, the
    same work as a tape that backpropagates both losses through one forward."""
    sg = jax.lax.stop_gradient
    g = {k: v for k, v in params.items() if k.startswith("g_")}
    d = {k: v for k, v in params.items() if k.startswith("d_")}
    d_frozen = {k: sg(v) for k, v in d.items()}
    stats = []
    fake_b = generator(g, "g_ab", a, stats, PRECISION)
    rec_a = generator(g, "g_ba", fake_b, stats, PRECISION)
    fake_a = generator(g, "g_ba", b, stats, PRECISION)
    rec_b = generator(g, "g_ab", fake_a, stats, PRECISION)
    # G loss: gradients into the generators only
    d_fake_b_g = discriminator(d_frozen, "d_b", fake_b, [], PRECISION)
    d_fake_a_g = discriminator(d_frozen, "d_a", fake_a, [], PRECISION)
    # D loss: fakes detached, gradients into the discriminators only; the batch-norm
    # statistics are those of train_step's d_b(fake_b), d_a(fake_a), d_a(a), d_b(b)
    d_fake_b = discriminator(d, "d_b", sg(fake_b), stats, PRECISION)
    d_fake_a = discriminator(d, "d_a", sg(fake_a), stats, PRECISION)
    d_real_a = discriminator(d, "d_a", a, stats, PRECISION)
    d_real_b = discriminator(d, "d_b", b, stats, PRECISION)
    t = {}
    t["g_adv_ab"] = bce_with_logits(d_fake_b_g, 1.0)
    t["g_adv_ba"] = bce_with_logits(d_fake_a_g, 1.0)
    t["cycle_a"] = mse(rec_a, a)
    t["cycle_b"] = mse(rec_b, b)
    t["g_total"] = t["g_adv_ab"] + t["g_adv_ba"] + CYCLE_WEIGHT * (t["cycle_a"] + t["cycle_b"])
    t["d_a"] = bce_with_logits(d_real_a, 1.0) + bce_with_logits(d_fake_a, 0.0)
    t["d_b"] = bce_with_logits(d_real_b, 1.0) + bce_with_logits(d_fake_b, 0.0)
    t["d_total"] = t["d_a"] + t["d_b"]
    return t["g_total"] + t["d_total"], (t, stats)


def train_step(state, a, b):
    params, running, m, v, step = state
    grads, (terms, stats) = jax.grad(step_objective, has_aux=True)(params, a, b)

    # batch-norm running statistics: one momentum update per call, in call order
    running = dict(running)
    for pre, (mean, var, count) in stats:
        mk, vk = f"{pre}.bn.running_mean", f"{pre}.bn.running_var"
        running[mk] = (1 - MOMENTUM) * running[mk] + MOMENTUM * mean
        running[vk] = (1 - MOMENTUM) * running[vk] + MOMENTUM * var * (count / (count - 1))

    # Adam, bias-corrected, all parameters at once
    step = step + 1
    t = step.astype(DTYPE)
    c1 = 1 - BETA1**t
    c2 = 1 - BETA2**t
    new_p, new_m, new_v = {}, {}, {}
    for k in params:
        gk = grads[k]
        mk = BETA1 * m[k] + (1 - BETA1) * gk
        vk = BETA2 * v[k] + (1 - BETA2) * gk * gk
        new_p[k] = params[k] - LR * (mk / c1) / (jnp.sqrt(vk / c2) + ADAM_EPS)
        new_m[k], new_v[k] = mk, vk
    return (new_p, running, new_m, new_v, step), terms


def analytic_gflop(batch, channels, size, base, feature_dim):
    """Rough count: 2·MAC of every conv / conv-transpose / linear in the forward
    (4 generator calls, 4 discriminator calls), ×3 for forward + backward. It
    over-counts slightly (no input gradient is needed for the real images)."""
    w = base
    enc = [(channels, w, size // 2), (w, 2 * w, size // 4), (2 * w, 4 * w, size // 8), (4 * w, 8 * w, size // 16)]
    enc_mac = sum(ci * co * 16 * s * s for ci, co, s in enc)  # per image, output side s
    dec = [(8 * w, 4 * w, size // 8), (4 * w, 2 * w, size // 4), (2 * w, w, size // 2), (w, channels, size)]
    dec_mac = sum(ci * co * 16 * (s // 2) ** 2 for ci, co, s in dec)  # input side s/2
    fc_mac = 8 * w * (size // 16) ** 2 * feature_dim + feature_dim
    fwd = 4 * (enc_mac + dec_mac) + 4 * (enc_mac + fc_mac)
    return 3 * 2 * fwd * batch / 1e9


def xla_gflop(compiled):
    try:
        ca = compiled.cost_analysis()
        if isinstance(ca, (list, tuple)):
            ca = ca[0]
        f = ca.get("flops") if ca else None
        return float(f) / 1e9 if f else None
    except Exception:  # cost analysis is optional and backend-dependent
        return None


# ---------------------------------------------------------------------------


def run(batch, args):
    key = jax.random.PRNGKey(args.seed)
    kp, ka, kb = jax.random.split(key, 3)
    params, running = init_params(kp, args.channels, args.size, args.base, args.feature_dim)
    zeros = {k: jnp.zeros_like(x) for k, x in params.items()}
    state = (params, running, zeros, {k: jnp.zeros_like(x) for k, x in params.items()}, jnp.zeros((), jnp.int32))
    shape = (batch, args.channels, args.size, args.size)
    a = jax.random.uniform(ka, shape, DTYPE, -1.0, 1.0)
    b = jax.random.uniform(kb, shape, DTYPE, -1.0, 1.0)
    jax.block_until_ready((state, a, b))
    n_params = sum(int(np.prod(x.shape)) for x in params.values())

    t0 = time.perf_counter()
    compiled = jax.jit(train_step, donate_argnums=(0,)).lower(state, a, b).compile()
    compile_s = time.perf_counter() - t0

    def show(i, terms):
        if args.verbose:
            print(f"  step {i:3d}  " + "  ".join(f"{k} {float(terms[k]):.5f}" for k in LOSS_TERMS), flush=True)

    state, terms = compiled(state, a, b)  # warm-up
    jax.block_until_ready((state, terms))
    show(1, terms)
    times, history = [], [terms]
    for i in range(args.steps):
        t0 = time.perf_counter()
        state, terms = compiled(state, a, b)
        jax.block_until_ready((state, terms))
        times.append(time.perf_counter() - t0)
        show(i + 2, terms)
        history.append(terms)
    finite = all(np.isfinite(float(t[k])) for t in history for k in LOSS_TERMS)
    sps = statistics.median(times)
    return {
        "batch": batch,
        "compile_s": compile_s,
        "seconds_per_step": sps,
        "images_per_s": batch / sps,
        "step_times_s": times,
        "parameters": n_params,
        "gflop_per_step_analytic": analytic_gflop(batch, args.channels, args.size, args.base, args.feature_dim),
        "gflop_per_step_xla": xla_gflop(compiled),
        "losses_finite": finite,
        "first_losses": {k: float(history[0][k]) for k in LOSS_TERMS},
        "last_losses": {k: float(history[-1][k]) for k in LOSS_TERMS},
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--size", type=int, default=64, help="image height = width (multiple of 16)")
    ap.add_argument("--channels", type=int, default=3)
    ap.add_argument("--base", type=int, default=64, help="base channels w")
    ap.add_argument("--feature-dim", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3, help="timed steps after one warm-up (median)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--verbose", action="store_true", help="print the loss terms of every step")
    args = ap.parse_args()
    assert args.size % 16 == 0, "--size must be a multiple of 16"
    assert args.steps >= 1

    devices = [str(d) for d in jax.devices()]
    print(f"jax {jax.__version__} on {', '.join(devices)} ({os.cpu_count()} CPUs); float32")
    print(
        f"model {args.channels}x{args.size}x{args.size}, base {args.base}, feature dim {args.feature_dim}; "
        f"median of {args.steps} step(s) after 1 warm-up"
    )
    runs = []
    for batch in args.batch:
        r = run(batch, args)
        runs.append(r)
        if not r["losses_finite"]:
            print(f"  WARNING: non-finite loss at batch {batch}")
    print()
    print(f"{'batch':>6} {'compile s':>10} {'s/step':>10} {'images/s':>10} {'GFLOP/step':>11} {'GFLOP/s':>9}")
    for r in runs:
        gf = r["gflop_per_step_xla"] or r["gflop_per_step_analytic"]
        print(
            f"{r['batch']:>6} {r['compile_s']:>10.2f} {r['seconds_per_step']:>10.4f} {r['images_per_s']:>10.2f} "
            f"{gf:>11.2f} {gf / r['seconds_per_step']:>9.2f}"
        )
    print("(GFLOP: XLA's cost analysis of the compiled step where available, else the analytic estimate)")
    if args.json:
        out = {
            "jax_version": jax.__version__,
            "devices": devices,
            "config": {
                "channels": args.channels,
                "size": args.size,
                "base_channels": args.base,
                "feature_dim": args.feature_dim,
                "steps": args.steps,
                "dtype": "float32",
            },
            "runs": runs,
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
