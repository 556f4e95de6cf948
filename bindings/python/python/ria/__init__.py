"""ria from Python: ria's models, explanations, reports and tape, numpy in and out.

    import ria
    model = ria.load("weights/demo.safetensors")
    e = model.explain("frame.jpg")   # or an H×W×3 uint8 array
    e["sentence"], e["attention"][0].shape, e["reasons"], e["actions"], e["warning"]
    report = ria.eval(model, "data", split="test", bootstrap=200)   # ria eval --json's dict

    t = ria.Tape()
    x = t.input(np.ones((2, 3)), requires_grad=True)
    loss = t.sum(t.relu(x))
    t.backward(loss); t.grad(x); print(t)

Every number comes from the Rust engine (docs/python.md lists each call).
"""

from ._ria import Model, Tape, Var, audit, baselines, from_state_dict, generate, gradcheck, load
from ._ria import eval  # noqa: A004 (ria.eval, as the command is named)

__all__ = ["Model", "Tape", "Var", "audit", "baselines", "eval", "from_state_dict", "generate", "gradcheck", "load"]
