#!/usr/bin/env python3
"""Generate golden test cases for loopgan's layer kernels.

Run from the repository root:  python3 data/golden/make_golden.py

Each case is one .safetensors file holding the random inputs, the upstream
gradient `grad_y`, and the expected forward output and gradients, with the op
and its parameters in the safetensors metadata.  Semantics follow PyTorch
(NCHW, float32).  See README.md in this directory for the format.

Inputs are drawn in float32 and stored as float32; the reference is computed in
float64 from exactly those float32 values, so the only error in the expected
tensors is the final rounding to float32.  Gradients come from jax.vjp rather
than hand-derived formulas, so they are independent of whatever derivation the
Rust code uses.
"""

import zlib
from pathlib import Path

import jax

# Must happen before any array is created, otherwise jnp silently uses float32.
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from safetensors import safe_open  # noqa: E402
from safetensors.numpy import load_file, save_file  # noqa: E402

OUT_DIR = Path(__file__).resolve().parent
BASE_SEED = 20240611


def rng_for(name):
    # Seed per case from its name, so adding/reordering cases never changes
    # the data of existing ones.
    return np.random.default_rng([BASE_SEED, zlib.crc32(name.encode())])


def randn(rng, shape, scale=1.0, loc=0.0):
    return (loc + scale * rng.standard_normal(shape)).astype(np.float32)


def f64(a):
    # Promote the stored float32 values exactly; the reference sees the same
    # numbers the Rust test will load.
    return jnp.asarray(np.asarray(a, dtype=np.float64))


def f32(a):
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).astype(np.float32))


# ---------------------------------------------------------------------------
# Op definitions (PyTorch semantics)
# ---------------------------------------------------------------------------


def conv2d(x, w, b, stride, padding):
    y = jax.lax.conv_general_dilated(
        x,
        w,
        window_strides=(stride, stride),
        padding=[(padding, padding), (padding, padding)],
        dimension_numbers=("NCHW", "OIHW", "NCHW"),
        precision=jax.lax.Precision.HIGHEST,
    )
    if b is not None:
        y = y + b[None, :, None, None]
    return y


def conv_transpose_out_size(size, k, stride, padding, output_padding):
    return (size - 1) * stride - 2 * padding + k + output_padding


def conv_transpose2d(x, w, b, stride, padding, output_padding):
    # Defined as the adjoint of conv2d instead of via lhs dilation: this makes
    # padding / output_padding handling correct by construction.  A weight in
    # PyTorch's transposed layout [Cin, Cout, kh, kw], read as OIHW, is a conv2d
    # from Cout to Cin channels; its input-gradient maps Cin -> Cout, which is
    # exactly conv_transpose2d.  output_padding only enters through the shape
    # of z (extra rows/cols the forward conv never reads get zero).
    n, _, h, wd = x.shape
    _, cout, kh, kw = w.shape
    ho = conv_transpose_out_size(h, kh, stride, padding, output_padding)
    wo = conv_transpose_out_size(wd, kw, stride, padding, output_padding)
    z = jnp.zeros((n, cout, ho, wo), dtype=x.dtype)
    z_out, pullback = jax.vjp(lambda z_: conv2d(z_, w, None, stride, padding), z)
    assert z_out.shape == x.shape, (z_out.shape, x.shape)
    (y,) = pullback(x)
    if b is not None:
        y = y + b[None, :, None, None]
    return y


def batch_norm2d_train(x, gamma, beta, eps):
    mean = jnp.mean(x, axis=(0, 2, 3))
    # Two-pass (centred) variance: exact enough in float64 even for mean ~ 1000.
    var = jnp.mean((x - mean[None, :, None, None]) ** 2, axis=(0, 2, 3))
    xhat = (x - mean[None, :, None, None]) / jnp.sqrt(var + eps)[None, :, None, None]
    return xhat * gamma[None, :, None, None] + beta[None, :, None, None], (mean, var)


def batch_norm2d_eval(x, gamma, beta, running_mean, running_var, eps):
    rm = running_mean[None, :, None, None]
    rv = running_var[None, :, None, None]
    return (x - rm) / jnp.sqrt(rv + eps) * gamma[None, :, None, None] + beta[None, :, None, None]


def leaky_relu(x, slope):
    # `x > 0` (not >=) puts x == 0 in the slope branch, so d/dx at 0 is slope,
    # matching PyTorch's leaky_relu backward.
    return jnp.where(x > 0, x, slope * x)


# ---------------------------------------------------------------------------
# Naive numpy references, used only as assertions on the JAX definitions
# ---------------------------------------------------------------------------


def naive_conv2d(x, w, b, s, p):
    n, cin, h, wd = x.shape
    cout, _, kh, kw = w.shape
    ho = (h + 2 * p - kh) // s + 1
    wo = (wd + 2 * p - kw) // s + 1
    xp = np.zeros((n, cin, h + 2 * p, wd + 2 * p))
    xp[:, :, p : p + h, p : p + wd] = x
    y = np.zeros((n, cout, ho, wo))
    for oy in range(ho):
        for ox in range(wo):
            patch = xp[:, :, oy * s : oy * s + kh, ox * s : ox * s + kw]
            y[:, :, oy, ox] = np.einsum("nchw,ochw->no", patch, w)
    if b is not None:
        y += b[None, :, None, None]
    return y


def naive_conv_transpose2d(x, w, b, s, p, op):
    n, cin, h, wd = x.shape
    _, cout, kh, kw = w.shape
    ho = conv_transpose_out_size(h, kh, s, p, op)
    wo = conv_transpose_out_size(wd, kw, s, p, op)
    y = np.zeros((n, cout, ho, wo))
    for iy in range(h):
        for ix in range(wd):
            for ky in range(kh):
                for kx in range(kw):
                    oy, ox = iy * s - p + ky, ix * s - p + kx
                    if 0 <= oy < ho and 0 <= ox < wo:
                        y[:, :, oy, ox] += np.einsum("nc,co->no", x[:, :, iy, ix], w[:, :, ky, kx])
    if b is not None:
        y += b[None, :, None, None]
    return y


def closed_form_bn_grad_x(x, gamma, grad_y, eps):
    # Standard batch-norm backward; cross-checks the vjp in training mode.
    m = x.shape[0] * x.shape[2] * x.shape[3]
    mean = x.mean(axis=(0, 2, 3), keepdims=True)
    var = ((x - mean) ** 2).mean(axis=(0, 2, 3), keepdims=True)
    inv = 1.0 / np.sqrt(var + eps)
    xhat = (x - mean) * inv
    g = grad_y * gamma[None, :, None, None]
    return inv / m * (m * g - g.sum(axis=(0, 2, 3), keepdims=True)
                      - xhat * (g * xhat).sum(axis=(0, 2, 3), keepdims=True))


def assert_close(got, want, what, tol=1e-10):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    err = np.max(np.abs(got - want)) / max(1.0, np.max(np.abs(want)))
    assert err < tol, f"{what}: relative error {err:.3e}"


# ---------------------------------------------------------------------------
# Case builders
# ---------------------------------------------------------------------------


def write_case(name, meta, inputs, expected):
    tensors = {k: f32(v) for k, v in {**inputs, **expected}.items()}
    meta = {k: str(v) for k, v in meta.items()}
    save_file(tensors, str(OUT_DIR / f"{name}.safetensors"), metadata=meta)


def conv2d_case(name, n, cin, h, w, cout, k, stride, padding, bias):
    rng = rng_for(name)
    x = randn(rng, (n, cin, h, w))
    wt = randn(rng, (cout, cin, k, k), 0.3)
    b = randn(rng, (cout,), 0.3) if bias else None
    ho = (h + 2 * padding - k) // stride + 1
    wo = (w + 2 * padding - k) // stride + 1
    gy = randn(rng, (n, cout, ho, wo))

    if bias:
        y, pb = jax.vjp(lambda x_, w_, b_: conv2d(x_, w_, b_, stride, padding), f64(x), f64(wt), f64(b))
        gx, gw, gb = pb(f64(gy))
    else:
        y, pb = jax.vjp(lambda x_, w_: conv2d(x_, w_, None, stride, padding), f64(x), f64(wt))
        gx, gw = pb(f64(gy))
    assert y.shape == gy.shape

    assert_close(y, naive_conv2d(np.float64(x), np.float64(wt), None if b is None else np.float64(b),
                                 stride, padding), f"{name} y vs naive")

    inputs = {"x": x, "weight": wt, "grad_y": gy}
    expected = {"y": y, "grad_x": gx, "grad_weight": gw}
    if bias:
        inputs["bias"] = b
        expected["grad_bias"] = gb
    write_case(name, {"op": "conv2d", "stride": stride, "padding": padding}, inputs, expected)


def conv_transpose2d_case(name, n, cin, h, w, cout, k, stride, padding, output_padding, bias):
    rng = rng_for(name)
    x = randn(rng, (n, cin, h, w))
    wt = randn(rng, (cin, cout, k, k), 0.3)  # PyTorch transposed layout
    b = randn(rng, (cout,), 0.3) if bias else None
    ho = conv_transpose_out_size(h, k, stride, padding, output_padding)
    wo = conv_transpose_out_size(w, k, stride, padding, output_padding)
    gy = randn(rng, (n, cout, ho, wo))

    def f(x_, w_, *b_):
        return conv_transpose2d(x_, w_, b_[0] if b_ else None, stride, padding, output_padding)

    args = (f64(x), f64(wt)) + ((f64(b),) if bias else ())
    y, pb = jax.vjp(f, *args)
    grads = pb(f64(gy))
    assert y.shape == gy.shape

    assert_close(y, naive_conv_transpose2d(np.float64(x), np.float64(wt),
                                           None if b is None else np.float64(b),
                                           stride, padding, output_padding), f"{name} y vs naive")

    inputs = {"x": x, "weight": wt, "grad_y": gy}
    expected = {"y": y, "grad_x": grads[0], "grad_weight": grads[1]}
    if bias:
        inputs["bias"] = b
        expected["grad_bias"] = grads[2]
    meta = {"op": "conv_transpose2d", "stride": stride, "padding": padding,
            "output_padding": output_padding}
    write_case(name, meta, inputs, expected)


def batch_norm2d_case(name, n, c, h, w, eps, momentum, training, x_loc=0.0):
    rng = rng_for(name)
    x = randn(rng, (n, c, h, w), 1.0, x_loc)
    gamma = (1.0 + randn(rng, (c,), 0.3)).astype(np.float32)
    beta = randn(rng, (c,), 0.3)
    running_mean = randn(rng, (c,), 0.5)
    running_var = rng.uniform(0.5, 2.0, (c,)).astype(np.float32)
    gy = randn(rng, (n, c, h, w))

    if training:
        y, pb, (mean, var) = jax.vjp(lambda x_, g_, b_: batch_norm2d_train(x_, g_, b_, eps),
                                     f64(x), f64(gamma), f64(beta), has_aux=True)
        m = n * h * w
        var_unbiased = var * m / (m - 1)
        new_rm = (1 - momentum) * f64(running_mean) + momentum * mean
        new_rv = (1 - momentum) * f64(running_var) + momentum * var_unbiased
    else:
        y, pb = jax.vjp(lambda x_, g_, b_: batch_norm2d_eval(x_, g_, b_, f64(running_mean),
                                                             f64(running_var), eps),
                        f64(x), f64(gamma), f64(beta))
        new_rm, new_rv = running_mean, running_var
    gx, ggamma, gbeta = pb(f64(gy))

    if training:
        assert_close(gx, closed_form_bn_grad_x(np.float64(x), np.float64(gamma), np.float64(gy), eps),
                     f"{name} grad_x vs closed form", tol=1e-8)

    inputs = {"x": x, "weight": gamma, "bias": beta, "running_mean": running_mean,
              "running_var": running_var, "grad_y": gy}
    expected = {"y": y, "grad_x": gx, "grad_weight": ggamma, "grad_bias": gbeta,
                "new_running_mean": new_rm, "new_running_var": new_rv}
    meta = {"op": "batch_norm2d", "eps": repr(eps), "momentum": repr(momentum),
            "training": "true" if training else "false"}
    write_case(name, meta, inputs, expected)


def leaky_relu_case(name, shape, slope):
    rng = rng_for(name)
    x = randn(rng, shape)
    # Exact zeros exercise the x > 0 vs x >= 0 boundary of the derivative.
    flat = x.reshape(-1)
    flat[rng.choice(flat.size, size=5, replace=False)] = 0.0
    gy = randn(rng, shape)

    y, pb = jax.vjp(lambda x_: leaky_relu(x_, slope), f64(x))
    (gx,) = pb(f64(gy))

    want_gx = np.float64(gy) * np.where(x > 0, 1.0, slope)
    assert_close(gx, want_gx, f"{name} grad_x vs closed form")

    write_case(name, {"op": "leaky_relu", "negative_slope": repr(slope)},
               {"x": x, "grad_y": gy}, {"y": y, "grad_x": gx})


def linear_case(name, n, fin, fout, bias):
    # PyTorch Linear: y = x·Wᵀ + b, weight [out, in].
    rng = rng_for(name)
    x = randn(rng, (n, fin))
    w = randn(rng, (fout, fin), scale=0.3)
    b = randn(rng, (fout,), scale=0.3) if bias else None
    gy = randn(rng, (n, fout))

    def f(x_, w_, *b_):
        y = x_ @ w_.T
        return y + b_[0] if b_ else y

    args = (f64(x), f64(w)) + ((f64(b),) if bias else ())
    y, pb = jax.vjp(f, *args)
    grads = pb(f64(gy))
    assert_close(grads[1], np.float64(gy).T @ np.float64(x), f"{name} grad_weight vs closed form")

    inputs = {"x": x, "weight": w, "grad_y": gy}
    expected = {"y": y, "grad_x": grads[0], "grad_weight": grads[1]}
    if bias:
        inputs["bias"] = b
        expected["grad_bias"] = grads[2]
    write_case(name, {"op": "linear"}, inputs, expected)


# ---------------------------------------------------------------------------


def main():
    conv2d_case("conv2d_k4s2p1_bias", n=2, cin=3, h=8, w=8, cout=5, k=4, stride=2, padding=1, bias=True)
    conv2d_case("conv2d_k3s1p1_nobias_odd", n=1, cin=4, h=7, w=5, cout=3, k=3, stride=1, padding=1, bias=False)
    conv2d_case("conv2d_k3s2p0_bias", n=2, cin=2, h=9, w=9, cout=4, k=3, stride=2, padding=0, bias=True)
    conv2d_case("conv2d_k1s1p0_1x1_nobias", n=3, cin=6, h=1, w=1, cout=2, k=1, stride=1, padding=0, bias=False)

    conv_transpose2d_case("conv_transpose2d_k4s2p1_bias", n=2, cin=5, h=4, w=4, cout=3, k=4,
                          stride=2, padding=1, output_padding=0, bias=True)
    conv_transpose2d_case("conv_transpose2d_k3s2p0_op1_nobias", n=1, cin=3, h=5, w=3, cout=2, k=3,
                          stride=2, padding=0, output_padding=1, bias=False)

    batch_norm2d_case("batch_norm2d_train", n=4, c=3, h=5, w=6, eps=1e-5, momentum=0.1, training=True)
    batch_norm2d_case("batch_norm2d_train_mean1000", n=4, c=3, h=5, w=6, eps=1e-5, momentum=0.1,
                      training=True, x_loc=1000.0)
    batch_norm2d_case("batch_norm2d_eval", n=4, c=3, h=5, w=6, eps=1e-5, momentum=0.1, training=False)

    leaky_relu_case("leaky_relu_slope0p2", (2, 3, 4, 5), 0.2)
    leaky_relu_case("leaky_relu_slope0_relu", (2, 3, 4, 5), 0.0)

    linear_case("linear_bias", n=3, fin=7, fout=5, bias=True)
    linear_case("linear_nobias_batch1", n=1, fin=12, fout=4, bias=False)

    # Read everything back as the Rust side will see it.
    total = 0
    for path in sorted(OUT_DIR.glob("*.safetensors")):
        total += path.stat().st_size
        loaded = load_file(str(path))
        with safe_open(str(path), framework="numpy") as f:
            meta = f.metadata()
        print(f"{path.name} ({path.stat().st_size} B) {meta}")
        for k in sorted(loaded):
            assert loaded[k].dtype == np.float32
            print(f"    {k:18s} {list(loaded[k].shape)}")
    print(f"total {total} B, jax {jax.__version__}")


if __name__ == "__main__":
    main()
