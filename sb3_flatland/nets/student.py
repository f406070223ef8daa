"""The student's network: one ReLU MLP per layer from a decision's inputs to its action logits, fitted by
cross-entropy to a planner's answers (the information probe's students, and the plan-reading ``maze`` agent).

Inputs are the named blocks of :mod:`sb3_flatland.observations.student_inputs`, side by side, standardised with the
mean and scale of the data the MLP was fitted on; logits are float32 ``[n, 3]`` (dispatch uses the first two).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.errors import StudentModelError
from sb3_flatland.observations.student_inputs import INPUT_WIDTHS, check_inputs, input_width


@dataclass
class FittedStudent:
    """One layer's MLP: weights and the input standardisation it was fitted with.

    :param inputs: the input names, in order.
    :param mean: float32 ``[F]``; :param scale: float32 ``[F]`` (standard deviation, 1 where constant).
    :param state: the torch ``state_dict`` of :func:`make_mlp`'s network.
    :param hidden: the hidden widths.
    """

    inputs: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    state: dict
    hidden: tuple[int, ...]

    def net(self):
        net = make_mlp(len(self.mean), self.hidden)
        net.load_state_dict(self.state)
        net.eval()
        return net

    def fits(self, layer: str) -> bool:
        """Whether its input width is that of its inputs at ``layer`` (``dispatch`` or ``routing``)."""
        return len(self.mean) == input_width(layer, self.inputs)

    def save(self, path: Path) -> None:
        import torch

        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save({"inputs": list(self.inputs), "mean": self.mean, "scale": self.scale, "state": self.state,
                    "hidden": list(self.hidden)}, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path | str, layer: Optional[str] = None) -> "FittedStudent":
        """The student saved at ``path``.

        :param layer: ``dispatch`` or ``routing``: also check that it is a model of that layer.
        :raises StudentModelError: for a missing file, one that is no saved student, inputs that do not exist, or
            (with ``layer``) a model of the other layer.
        """
        import torch

        path = Path(path)
        if not path.is_file():
            raise StudentModelError(f"no student model at {path}")
        try:
            d = torch.load(path, weights_only=False)
            student = cls(check_inputs(d["inputs"]), d["mean"], d["scale"], d["state"], tuple(d["hidden"]))
        except StudentModelError as exc:
            raise StudentModelError(f"{path}: {exc}") from None
        except Exception as exc:  # torch raises many kinds for a file that is no pickled dict of ours
            raise StudentModelError(f"{path} is not a saved student model ({type(exc).__name__}: {exc})") from None
        if layer is not None and not student.fits(layer):
            other = [k for k in INPUT_WIDTHS if k != layer and student.fits(k)]
            raise StudentModelError(
                f"{path} takes {len(student.mean)} inputs, not the {input_width(layer, student.inputs)} of "
                f"{'+'.join(student.inputs)} at the {layer} layer" + (f": a model of the {other[0]} layer" if other else ""))
        return student


def make_mlp(n_in: int, hidden: Sequence[int] = (256, 256)):
    """A ReLU MLP from ``n_in`` inputs to 3 logits (dispatch uses the first two)."""
    import torch.nn as nn

    layers: list = []
    for w in hidden:
        layers += [nn.Linear(n_in, w), nn.ReLU()]
        n_in = w
    layers.append(nn.Linear(n_in, 3))
    return nn.Sequential(*layers)


def masked_argmax(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """int64 ``[n]``: the best allowed action per row."""
    return np.argmax(np.where(mask, logits, -np.inf), axis=1)


def fit(x: np.ndarray, mask: np.ndarray, label: np.ndarray, inputs: Sequence[str], epochs: int = 20,
        hidden: Sequence[int] = (256, 256), seed: int = 0, batch_size: int = 512, lr: float = 1e-3) -> FittedStudent:
    """Fit one layer's MLP by cross-entropy over the allowed actions (Adam, fixed epochs, seeded).

    :param x: float32 ``[n, F]`` inputs; :param mask: bool ``[n, 3]`` allowed actions; :param label: int64 ``[n]``.
    """
    import torch

    torch.set_num_threads(1)  # small nets: threads only contend with the roll-out workers beside them
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mean = x.mean(axis=0).astype(np.float32)
    scale = x.std(axis=0).astype(np.float32)
    scale[scale < 1e-6] = 1.0
    xt = torch.as_tensor((x - mean) / scale, dtype=torch.float32)
    mt = torch.as_tensor(mask)
    yt = torch.as_tensor(label)
    net = make_mlp(x.shape[1], hidden)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n = len(label)
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(n))
        for lo in range(0, n, batch_size):
            idx = order[lo: lo + batch_size]
            logits = net(xt[idx]).masked_fill(~mt[idx], -1e9)
            loss = torch.nn.functional.cross_entropy(logits, yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    return FittedStudent(tuple(inputs), mean, scale, state, tuple(hidden))


def predict(student: FittedStudent, x: np.ndarray, mask: np.ndarray, net=None) -> np.ndarray:
    """int64 ``[n]``: the student's deterministic answers.

    :param net: the student's network, built once by the caller that answers many times (default: built here).
    """
    import torch

    net = student.net() if net is None else net
    with torch.no_grad():
        logits = net(torch.as_tensor((x - student.mean) / student.scale, dtype=torch.float32)).numpy()
    return masked_argmax(logits, mask)
