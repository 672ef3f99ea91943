"""Reference gradients of one loopgan training step (the coupled GANs' G and D losses) in JAX.

Reads the fixture's initial checkpoint and its two PNG folders, runs the coupled
GANs' forward in float64, and writes

- expected_grads.safetensors: ∂(G loss)/∂p for every generator parameter and
  ∂(D loss)/∂p for every discriminator parameter (float32, checkpoint names);
  with SGD at lr 1, `init − after` of a one-step run must equal these. The loss
  terms are in the metadata (decimal strings, LOSS_COLUMNS' names).
- expected_running_stats.safetensors: every batch-norm running mean / variance
  after the step (momentum 0.1, unbiased batch variance, one update per call in
  the order train_step makes the calls).

With --base CKPT it first writes init.safetensors from CKPT (a `loopgan train
--steps 0` checkpoint) with biases, batch-norm β and the running statistics
perturbed away from their DCGAN values (0, 0, 0 / 1), so that the check also
covers the paths an all-zero bias would hide.

See README.md for how the fixture is regenerated.

Importing this file has no side effects (benches/jax_step.py imports its layers and
model): float64 is switched on in main(), and the checkpoint and PNG libraries are
imported where they are used, so an importer needs only jax and numpy.
"""

import argparse
import json
import os
import zlib

import jax
import jax.numpy as jnp
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
EPS = 1e-5
MOMENTUM = 0.1
SLOPE = 0.2
CYCLE_WEIGHT = 1.0
HI = jax.lax.Precision.HIGHEST


# ---------------------------------------------------------------------------
# Checkpoints (loopgan's format: f32 tensors, metadata config / step / crc32, the
# tensors-only checksum that loopgan reads besides its own crc32_all)
# ---------------------------------------------------------------------------


def read_ckpt(path):
    from safetensors import safe_open

    with safe_open(path, "np") as f:
        meta = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    return tensors, meta


def crc32_of(tensors):
    # checkpoint.rs: CRC-32 over (name bytes, little-endian f32 bytes) in name order
    crc = 0
    for name in sorted(tensors):
        crc = zlib.crc32(name.encode(), crc)
        crc = zlib.crc32(np.ascontiguousarray(tensors[name], dtype="<f4").tobytes(), crc)
    return f"{crc & 0xFFFFFFFF:08x}"


def write_ckpt(path, tensors, meta):
    from safetensors.numpy import save_file

    tensors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()}
    meta = dict(meta)
    meta["crc32"] = crc32_of(tensors)
    save_file(tensors, path, metadata=meta)


def perturb(tensors, seed=11):
    """Non-DCGAN values for the parameters an initial checkpoint has at 0 or 1."""
    rng = np.random.default_rng(seed)
    out = {}
    for name in sorted(tensors):
        v = tensors[name].astype(np.float64)
        if name.endswith("bn.bias") or name.endswith("conv.bias") or name.endswith("fc1.bias"):
            v = rng.normal(0.0, 0.1, v.shape)
        elif name.endswith("fc2.bias"):
            v = rng.normal(0.0, 0.3, v.shape)
        elif name.endswith("bn.weight"):
            v = v + rng.normal(0.0, 0.1, v.shape)
        elif name.endswith("running_mean"):
            v = rng.normal(0.0, 0.1, v.shape)
        elif name.endswith("running_var"):
            v = rng.uniform(0.5, 1.5, v.shape)
        out[name] = v.astype(np.float32)
    return out


# ---------------------------------------------------------------------------
# Layers, PyTorch semantics (NCHW)
# ---------------------------------------------------------------------------


# `precision` (here and in the model below): HIGHEST for this reference, so that no backend
# rounds the products below float64; benches/jax_step.py passes None, XLA's default, to
# time the step as a JAX user would run it.


def conv2d(x, w, precision=HI):
    """k4 s2 p1, no bias; w [out, in, 4, 4] (cross-correlation, as PyTorch)."""
    return jax.lax.conv_general_dilated(
        x, w, (2, 2), [(1, 1), (1, 1)], dimension_numbers=("NCHW", "OIHW", "NCHW"), precision=precision
    )


def conv_transpose2d(x, w, precision=HI):
    """k4 s2 p1; w in PyTorch's [in, out, 4, 4] layout. Defined as the adjoint of
    conv2d: read as OIHW, w is a conv2d from `out` to `in` channels, and its input
    gradient maps `in` to `out` channels — exactly PyTorch's conv_transpose2d."""
    n, _, h, wd = x.shape
    z = jnp.zeros((n, w.shape[1], 2 * h, 2 * wd), x.dtype)
    y, pullback = jax.vjp(lambda z_: conv2d(z_, w, precision), z)
    assert y.shape == x.shape, (y.shape, x.shape)
    return pullback(x)[0]


def batch_norm_train(x, gamma, beta):
    """Batch statistics, biased variance; returns y and (mean, biased var, count)."""
    mean = jnp.mean(x, axis=(0, 2, 3))
    var = jnp.mean((x - mean[None, :, None, None]) ** 2, axis=(0, 2, 3))
    xhat = (x - mean[None, :, None, None]) / jnp.sqrt(var + EPS)[None, :, None, None]
    count = x.shape[0] * x.shape[2] * x.shape[3]
    return xhat * gamma[None, :, None, None] + beta[None, :, None, None], (mean, var, count)


def leaky_relu(x, slope):
    return jnp.where(x > 0, x, slope * x)


def bce_with_logits(x, t):
    """Mean over the batch of the stable form max(x, 0) − x·t + log(1 + e^−|x|)."""
    return jnp.mean(jnp.maximum(x, 0) - x * t + jnp.log1p(jnp.exp(-jnp.abs(x))))


def mse(a, b):
    return jnp.mean((a - b) ** 2)


# ---------------------------------------------------------------------------
# The model (as src/nn/model.rs builds it)
# ---------------------------------------------------------------------------


def encoder(p, net, x, stats, precision=HI):
    """enc1 = LReLU(conv), enc2..4 = LReLU(BN(conv)); the four outputs."""
    outs = []
    h = x
    for i in range(1, 5):
        pre = f"{net}.enc{i}"
        h = conv2d(h, p[f"{pre}.conv.weight"], precision)
        if i > 1:
            h, s = batch_norm_train(h, p[f"{pre}.bn.weight"], p[f"{pre}.bn.bias"])
            stats.append((pre, s))
        h = leaky_relu(h, SLOPE)
        outs.append(h)
    return outs


def generator(p, net, x, stats, precision=HI):
    e = encoder(p, net, x, stats, precision)
    h = e[3]
    for i in range(1, 4):
        pre = f"{net}.dec{i}"
        h = conv_transpose2d(h, p[f"{pre}.conv.weight"], precision)
        h, s = batch_norm_train(h, p[f"{pre}.bn.weight"], p[f"{pre}.bn.bias"])
        stats.append((pre, s))
        # skip connections: dec1 + enc3, dec2 + enc2, dec3 + enc1
        h = jnp.maximum(h, 0) + e[3 - i]
    y = conv_transpose2d(h, p[f"{net}.dec4.conv.weight"], precision) + p[f"{net}.dec4.conv.bias"][None, :, None, None]
    return jnp.tanh(y)


def discriminator(p, net, x, stats, precision=HI):
    e = encoder(p, net, x, stats, precision)
    flat = e[3].reshape(e[3].shape[0], -1)  # row-major NCHW
    features = jnp.dot(flat, p[f"{net}.fc1.weight"].T, precision=precision) + p[f"{net}.fc1.bias"]
    h = leaky_relu(features, SLOPE)
    return jnp.dot(h, p[f"{net}.fc2.weight"].T, precision=precision) + p[f"{net}.fc2.bias"]


def step_losses(p, a, b):
    """Every loss term of Trainer::train_step, and the batch statistics of each
    batch-norm call in the order train_step makes them."""
    stats = []
    # train_step runs g_ab(a) with g_ba(b), then g_ba(fake_b) with g_ab(fake_a)
    fake_b = generator(p, "g_ab", a, stats)
    fake_a = generator(p, "g_ba", b, stats)
    rec_a = generator(p, "g_ba", fake_b, stats)
    rec_b = generator(p, "g_ab", fake_a, stats)
    d_fake_b = discriminator(p, "d_b", fake_b, stats)
    d_fake_a = discriminator(p, "d_a", fake_a, stats)
    d_real_a = discriminator(p, "d_a", a, stats)
    d_real_b = discriminator(p, "d_b", b, stats)
    t = {}
    t["g_adv_ab"] = bce_with_logits(d_fake_b, 1.0)
    t["g_adv_ba"] = bce_with_logits(d_fake_a, 1.0)
    t["cycle_a"] = mse(rec_a, a)
    t["cycle_b"] = mse(rec_b, b)
    t["g_total"] = t["g_adv_ab"] + t["g_adv_ba"] + CYCLE_WEIGHT * (t["cycle_a"] + t["cycle_b"])
    t["d_a"] = bce_with_logits(d_real_a, 1.0) + bce_with_logits(d_fake_a, 0.0)
    t["d_b"] = bce_with_logits(d_real_b, 1.0) + bce_with_logits(d_fake_b, 0.0)
    t["d_total"] = t["d_a"] + t["d_b"]
    return t, stats


# ---------------------------------------------------------------------------
# Self-checks of the layer definitions against naive loops
# ---------------------------------------------------------------------------


def naive_conv2d(x, w):
    n, cin, h, wd = x.shape
    cout = w.shape[0]
    xp = np.zeros((n, cin, h + 2, wd + 2))
    xp[:, :, 1 : h + 1, 1 : wd + 1] = x
    y = np.zeros((n, cout, h // 2, wd // 2))
    for oy in range(h // 2):
        for ox in range(wd // 2):
            y[:, :, oy, ox] = np.einsum("nchw,ochw->no", xp[:, :, 2 * oy : 2 * oy + 4, 2 * ox : 2 * ox + 4], w)
    return y


def naive_conv_transpose2d(x, w):
    """PyTorch's definition: each input pixel scatters w[ci, co] into the output."""
    n, cin, h, wd = x.shape
    cout = w.shape[1]
    y = np.zeros((n, cout, 2 * h + 2, 2 * wd + 2))  # padded by 1 on each side
    for iy in range(h):
        for ix in range(wd):
            y[:, :, 2 * iy : 2 * iy + 4, 2 * ix : 2 * ix + 4] += np.einsum("nc,cokl->nokl", x[:, :, iy, ix], w)
    return y[:, :, 1:-1, 1:-1]


def self_check():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 3, 6, 8))
    w = rng.normal(size=(5, 3, 4, 4))
    np.testing.assert_allclose(np.asarray(conv2d(x, w)), naive_conv2d(x, w), rtol=1e-12, atol=1e-12)
    wt = rng.normal(size=(3, 5, 4, 4))
    np.testing.assert_allclose(
        np.asarray(conv_transpose2d(x, wt)), naive_conv_transpose2d(x, wt), rtol=1e-12, atol=1e-12
    )


# ---------------------------------------------------------------------------


def load_folder(d, channels):
    """Sorted PNGs as [N, C, H, W] in [−1, 1] (v/255·2 − 1)."""
    from PIL import Image

    names = sorted(f for f in os.listdir(d) if f.lower().endswith(".png"))
    imgs = []
    for n in names:
        im = Image.open(os.path.join(d, n))
        assert im.mode == ("L" if channels == 1 else "RGB"), (n, im.mode)
        v = np.asarray(im, dtype=np.float64)
        v = v[None] if channels == 1 else v.transpose(2, 0, 1)
        imgs.append(v / 255.0 * 2.0 - 1.0)
    return np.stack(imgs)


def main():
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", help="a `loopgan train --steps 0` checkpoint to perturb into init.safetensors")
    ap.add_argument("--dir", default=HERE, help="the fixture folder (init.safetensors, a/, b/)")
    args = ap.parse_args()
    self_check()

    init_path = os.path.join(args.dir, "init.safetensors")
    if args.base:
        tensors, meta = read_ckpt(args.base)
        config = json.loads(meta["config"])
        # keep only the model's sizes and the seed: paths of the making run mean nothing here
        keep = ["image_channels", "image_height", "image_width", "base_channels", "feature_dim", "seed"]
        config = {k: config[k] for k in keep if k in config}
        tensors = {k: v for k, v in tensors.items() if not k.startswith("adam.")}
        write_ckpt(init_path, perturb(tensors), {"config": json.dumps(config, sort_keys=True), "step": "0"})

    tensors, meta = read_ckpt(init_path)
    config = json.loads(meta["config"])
    c = config["image_channels"]
    a = load_folder(os.path.join(args.dir, "a"), c)
    b = load_folder(os.path.join(args.dir, "b"), c)
    assert a.shape[1:] == (c, config["image_height"], config["image_width"]), a.shape
    assert a.shape == b.shape, (a.shape, b.shape)

    running = {k for k in tensors if "running_" in k}
    params = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in tensors.items() if k not in running}
    g_names = sorted(k for k in params if k.startswith("g_"))
    d_names = sorted(k for k in params if k.startswith("d_"))
    assert len(g_names) + len(d_names) == len(params)

    # G loss into the generators only, D loss into the discriminators only; taking
    # ∂(D loss)/∂(discriminator params) is the same as detaching the fakes.
    def loss_of(term, names):
        def f(sub):
            full = dict(params)
            full.update(sub)
            t, _ = step_losses(full, a, b)
            return t[term]

        return jax.grad(f)({k: params[k] for k in names})

    grads = {}
    grads.update(loss_of("g_total", g_names))
    grads.update(loss_of("d_total", d_names))
    terms, stats = step_losses(params, a, b)

    # running statistics: one momentum update per batch-norm call, in call order
    rs = {k: tensors[k].astype(np.float64) for k in running}
    for pre, (mean, var, count) in stats:
        m_key, v_key = f"{pre}.bn.running_mean", f"{pre}.bn.running_var"
        rs[m_key] = (1 - MOMENTUM) * rs[m_key] + MOMENTUM * np.asarray(mean)
        rs[v_key] = (1 - MOMENTUM) * rs[v_key] + MOMENTUM * np.asarray(var) * count / (count - 1)
    assert len(stats) == 2 * 2 * 6 + 2 * 2 * 3, len(stats)

    loss_meta = {k: repr(float(v)) for k, v in terms.items()}
    loss_meta["source"] = "data/gan_step/make_gan_step.py (jax float64)"
    # with their checksum, as loopgan refuses a file without one
    write_ckpt(
        os.path.join(args.dir, "expected_grads.safetensors"),
        {k: np.asarray(v, dtype=np.float32) for k, v in sorted(grads.items())},
        loss_meta,
    )
    write_ckpt(
        os.path.join(args.dir, "expected_running_stats.safetensors"),
        {k: v.astype(np.float32) for k, v in sorted(rs.items())},
        {"source": loss_meta["source"]},
    )
    for k, v in terms.items():
        print(f"{k:10s} {float(v):.9f}")
    print(f"{len(grads)} gradients, {len(rs)} running statistics written to {args.dir}")


if __name__ == "__main__":
    main()
