"""ria.Tape and ria.gradcheck: the engine's ops from Python against numpy written out
by hand, its backward against the derivatives written out by hand, and the gradient
check passing a correct graph and failing a broken one."""

import numpy as np
import pytest

import ria

rng = np.random.default_rng(7)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def conv2d_reference(x, w, b, stride, padding):
    n, c, h, wd = x.shape
    o, _, kh, kw = w.shape
    xp = np.pad(x, ((0, 0), (0, 0), (padding, padding), (padding, padding)))
    oh, ow = (h + 2 * padding - kh) // stride + 1, (wd + 2 * padding - kw) // stride + 1
    y = np.zeros((n, o, oh, ow))
    for i in range(oh):
        for j in range(ow):
            patch = xp[:, :, i * stride : i * stride + kh, j * stride : j * stride + kw]
            y[:, :, i, j] = np.einsum("nckl,ockl->no", patch, w) + b
    return y


def test_forward_values_are_numpys():
    t = ria.Tape("float64")
    a, b = rng.normal(size=(3, 4)), rng.normal(size=(4, 5))
    va, vb = t.input(a), t.input(b)
    np.testing.assert_allclose(t.value(t.matmul(va, vb)), a @ b, rtol=1e-12)
    np.testing.assert_allclose(t.value(t.matmul(va, va, transpose_b=True)), a @ a.T, rtol=1e-12)
    np.testing.assert_allclose(t.value(t.relu(va)), np.maximum(a, 0))
    s = t.value(t.softmax(va))
    np.testing.assert_allclose(s, np.exp(a) / np.exp(a).sum(-1, keepdims=True), rtol=1e-12)
    x, w, bias = rng.normal(size=(2, 3, 6, 5)), rng.normal(size=(4, 3, 3, 3)), rng.normal(size=4)
    y = t.conv2d(t.input(x), t.input(w), t.input(bias), stride=2, padding=1)
    assert y.shape == [2, 4, 3, 3]
    np.testing.assert_allclose(t.value(y), conv2d_reference(x, w, bias, 2, 1), rtol=1e-10, atol=1e-12)
    assert t.value(t.sum(va)).item() == pytest.approx(a.sum(), rel=1e-12)


def test_lstm_cell_is_pytorchs_equations():
    bsz, i, h = 2, 3, 4
    x, h0, c0 = rng.normal(size=(bsz, i)), rng.normal(size=(bsz, h)), rng.normal(size=(bsz, h))
    wi, wh = rng.normal(size=(4 * h, i)), rng.normal(size=(4 * h, h))
    bi, bh = rng.normal(size=4 * h), rng.normal(size=4 * h)
    t = ria.Tape("float64")
    h1, c1 = t.lstm_cell(*[t.input(v) for v in (x, h0, c0, wi, wh, bi, bh)])
    gates = x @ wi.T + bi + h0 @ wh.T + bh
    ig, fg, gg, og = np.split(gates, 4, axis=1)  # PyTorch's order: i, f, g, o
    c = sigmoid(fg) * c0 + sigmoid(ig) * np.tanh(gg)
    np.testing.assert_allclose(t.value(c1), c, rtol=1e-12)
    np.testing.assert_allclose(t.value(h1), sigmoid(og) * np.tanh(c), rtol=1e-12)


def test_backward_is_the_derivative_written_out():
    a, b = rng.normal(size=(3, 4)), rng.normal(size=(4, 2))
    t = ria.Tape("float64")
    va, vb = t.input(a, requires_grad=True), t.input(b, requires_grad=True)
    y = t.relu(t.matmul(va, vb))
    loss = t.sum(y)
    t.backward(loss)
    mask = (a @ b > 0).astype(float)
    np.testing.assert_allclose(t.grad(va), mask @ b.T, rtol=1e-12)
    np.testing.assert_allclose(t.grad(vb), a.T @ mask, rtol=1e-12)
    # Cross-entropy: softmax minus the one-hot target, over the rows.
    logits = rng.normal(size=(3, 5))
    t = ria.Tape("float64")
    v = t.input(logits, requires_grad=True)
    t.backward(t.cross_entropy(v, [1, 4, 0]))
    p = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    p[[0, 1, 2], [1, 4, 0]] -= 1
    np.testing.assert_allclose(t.grad(v), p / 3, rtol=1e-12)


def test_the_tape_prints_as_ria_trace_does():
    t = ria.Tape()
    x = t.input(np.ones((2, 3), np.float32), requires_grad=True)
    w = t.input(np.ones((3, 4), np.float32))
    t.relu(t.matmul(x, w))
    text = str(t)
    assert text.startswith("tape (recording): 4 values, 2 ops"), text
    assert "%2 [2, 4] = matmul(%0 [2, 3], %1 [3, 4])" in text, text
    assert "relu(%2 [2, 4])" in text, text
    assert len(t) == 2 and t.dtype == "float32"
    assert t.value(x).dtype == np.float32


def test_gradcheck_passes_a_correct_graph():
    def f(t, x, w, h, c, wi, wh, bi, bh):
        hs, cs = t.lstm_cell(t.tanh(t.matmul(x, w)), h, c, wi, wh, bi, bh)
        return t.softmax(t.add(hs, cs))

    bsz, i, hid = 2, 3, 4
    inputs = [
        rng.normal(size=(bsz, 5)),
        rng.normal(size=(5, i)),
        rng.normal(size=(bsz, hid)),
        rng.normal(size=(bsz, hid)),
        rng.normal(size=(4 * hid, i)),
        rng.normal(size=(4 * hid, hid)),
        rng.normal(size=4 * hid),
        rng.normal(size=4 * hid),
    ]
    r = ria.gradcheck(f, inputs)
    assert r["passed"], r
    assert r["max_rel_error"] < 1e-8 and r["coords"] > 8 * 4
    conv = ria.gradcheck(lambda t, x, w: t.conv2d(x, w, padding=1), [rng.normal(size=(1, 2, 5, 5)), rng.normal(size=(3, 2, 3, 3))])
    assert conv["passed"], conv


def test_gradcheck_fails_a_graph_that_breaks_the_chain():
    # The value taken off the tape and put back as a new leaf: backward cannot reach x
    # through it, the finite difference can. A check that passed this would cry nothing.
    def detached(t, x):
        y = t.tanh(x)
        return t.mul(t.input(t.value(y)), y)

    r = ria.gradcheck(detached, [rng.normal(size=(3, 2))])
    assert not r["passed"] and r["max_rel_error"] > 0.1, r


def test_gradcheck_skips_a_kink_rather_than_judging_it():
    x = np.array([[0.0, 1.0, -1.0]])
    r = ria.gradcheck(lambda t, v: t.relu(v), [x])
    assert r["skipped"] == 1 and r["coords"] == 2 and r["passed"], r


def test_wrong_shapes_and_uses_raise_value_error():
    t = ria.Tape()
    a, b = t.input(np.ones((2, 3))), t.input(np.ones((2, 3)))
    with pytest.raises(ValueError, match="matmul"):
        t.matmul(a, b)
    with pytest.raises(ValueError, match="rank 4"):
        t.conv2d(a, b)
    with pytest.raises(ValueError, match="lstm_cell"):
        t.lstm_cell(a, a, a, a, a, a, a)
    with pytest.raises(ValueError, match="not a scalar"):
        t.backward(a)
    with pytest.raises(ValueError, match="another tape"):
        ria.Tape().relu(a)
    with pytest.raises(ValueError, match="NaN"):
        t.input(np.array([np.nan]))
    with pytest.raises(ValueError, match="dtype"):
        ria.Tape("int8")
    loss = t.sum(t.mul(a, b))
    t.backward(loss)
    with pytest.raises(ValueError, match="backward has run"):
        t.relu(a)
    with pytest.raises(ValueError, match="must return"):
        ria.gradcheck(lambda t, x: 3, [np.ones(2)])
