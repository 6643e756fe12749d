r"""Learned IK: a small network :math:`q = f(x)` fitted to forward-kinematics samples of one arm.

Data: :math:`N` configurations drawn uniformly inside the joint limits, their frame poses by
Pinocchio. Input features (standardised with the training mean and deviation): the position
[m] and, for pose targets, the first two columns of the rotation (a continuous 6-D
representation of SO(3)). Outputs: :math:`(\cos q_i, \sin q_i)` per revolute or continuous
joint (an angle and the same angle plus :math:`2\pi` are the same pose, so the network never
has to choose between them) and the standardised value of a prismatic joint. The prediction
maps back by :math:`\operatorname{atan2}`, shifted by :math:`2\pi` nearest ``robot.q_ref`` within
the limits, then clipped into them.

The network (:class:`MLP`) is a tanh multilayer perceptron in plain numpy, trained by Adam on
the mean squared error; no dependency beyond numpy. IK is many-valued (up to 8 branches for a
UR arm, a self-motion manifold for a redundant one) and a least-squares fit averages the
branches, so the prediction alone is coarse (centimetres); its use is as a *warm start*
(:class:`LearnedWarmStartIK`): the QP stack starts from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.classic.base import IKMethod, Outcome
from wbik.classic.target import Target
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot


class MLP:
    r"""Multilayer perceptron :math:`y = W_L \tanh(\cdots \tanh(W_1 x + b_1) \cdots) + b_L`.

    Parameters
    ----------
    sizes : sequence of int
        Layer widths, input first, output last.
    seed : int
        Seed of the Glorot-uniform initialisation.
    """

    def __init__(self, sizes: list[int] | tuple[int, ...], seed: int = 0) -> None:
        if len(sizes) < 2 or any(int(s) < 1 for s in sizes):
            raise InvalidInputError(f"MLP sizes must be >= 2 positive widths, got {sizes}")
        rng = np.random.default_rng(seed)
        self.sizes = [int(s) for s in sizes]
        self.params: list[np.ndarray] = []
        for n_in, n_out in zip(self.sizes[:-1], self.sizes[1:]):
            bound = np.sqrt(6.0 / (n_in + n_out))
            self.params += [rng.uniform(-bound, bound, (n_in, n_out)), np.zeros(n_out)]

    def forward(self, X: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Output (m, n_out) and the hidden activations (for :meth:`gradient`)."""
        acts = [X]
        h = X
        n = len(self.params) // 2
        for k in range(n):
            z = h @ self.params[2 * k] + self.params[2 * k + 1]
            h = np.tanh(z) if k < n - 1 else z
            acts.append(h)
        return h, acts

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.forward(np.atleast_2d(X))[0]

    def loss_and_gradient(self, X: np.ndarray, Y: np.ndarray) -> tuple[float, list[np.ndarray]]:
        r"""Mean squared error :math:`\frac{1}{m}\sum \|y - \hat y\|^2` and its gradient."""
        out, acts = self.forward(X)
        m = X.shape[0]
        diff = out - Y
        loss = float(np.sum(diff * diff) / m)
        delta = 2.0 * diff / m
        grads: list[np.ndarray] = [None] * len(self.params)  # type: ignore[list-item]
        n = len(self.params) // 2
        for k in range(n - 1, -1, -1):
            grads[2 * k] = acts[k].T @ delta
            grads[2 * k + 1] = delta.sum(axis=0)
            if k:
                delta = (delta @ self.params[2 * k].T) * (1.0 - acts[k] ** 2)
        return loss, grads

    def fit(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        *,
        epochs: int = 100,
        batch: int = 32,
        lr: float = 3e-3,
        seed: int = 0,
        progress: Callable[[int, int, float], None] | None = None,
    ) -> list[float]:
        """Adam (Kingma and Ba) on minibatches; the learning rate decays to lr/10. Returns losses.

        Small batches (32) keep every product below OpenBLAS's threading threshold: on a
        loaded machine its threads made a 256 x 128 product 20 times slower than one thread.
        """
        rng = np.random.default_rng(seed)
        m1 = [np.zeros_like(p) for p in self.params]
        m2 = [np.zeros_like(p) for p in self.params]
        b1, b2, eps = 0.9, 0.999, 1e-8
        step = 0
        losses = []
        for epoch in range(epochs):
            rate = lr * (0.1 ** (epoch / max(epochs - 1, 1)))
            order = rng.permutation(X.shape[0])
            total = 0.0
            for start in range(0, X.shape[0], batch):
                idx = order[start : start + batch]
                loss, grads = self.loss_and_gradient(X[idx], Y[idx])
                total += loss * idx.size
                step += 1
                for p, g, a, b in zip(self.params, grads, m1, m2):
                    a *= b1
                    a += (1 - b1) * g
                    b *= b2
                    b += (1 - b2) * g * g
                    p -= rate * (a / (1 - b1**step)) / (np.sqrt(b / (1 - b2**step)) + eps)
            losses.append(total / X.shape[0])
            if progress is not None:
                progress(epoch + 1, epochs, losses[-1])
        return losses


def pose_features(R: np.ndarray | None, p: np.ndarray) -> np.ndarray:
    """Raw input features: position (3) [m], then R's first two columns (6) for a pose."""
    return p if R is None else np.concatenate([p, R[:, 0], R[:, 1]])


class LearnedIK(IKMethod):
    """A trained network's prediction as an IK answer (not refined).

    Parameters
    ----------
    robot, frame, tolerance
        See :class:`~wbik.classic.base.IKMethod`.
    mode : {"pose", "position"}
        What the network is trained on (its input features).
    hidden : tuple of int
        Hidden layer widths (default (64, 64)).
    samples, epochs, batch, seed
        Training set size, epochs, minibatch size and seed of :meth:`train`, run at
        construction unless ``train=False`` (then call :meth:`train` or :meth:`load`).
    progress : callable, optional
        ``progress(epoch, epochs, loss)`` during training.
    """

    name = "learned"
    iterative = False

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        *,
        mode: str = "pose",
        hidden: tuple[int, ...] = (64, 64),
        samples: int = 20000,
        epochs: int = 60,
        batch: int = 32,
        seed: int = 0,
        train: bool = True,
        progress: Callable[[int, int, float], None] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, frame, seed=seed, **kwargs)
        if mode not in ("pose", "position"):
            raise InvalidInputError(f"mode must be 'pose' or 'position', got {mode!r}")
        self.chain.require_one_dof("LearnedIK", ("revolute", "continuous", "prismatic"))
        self.mode = mode
        self.solves_pose = mode == "pose"
        self.hidden = tuple(int(h) for h in hidden)
        self.seed = seed
        self.net: MLP | None = None
        self.training_time = 0.0
        self.losses: list[float] = []
        self.batch = int(batch)
        if train:
            self.train(samples, epochs=epochs, seed=seed, progress=progress)

    # ------------------------------------------------------------------ data
    def sample(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``n`` configurations inside the limits, their features (n, 3|9) and outputs."""
        rng = np.random.default_rng(seed)
        chain = self.chain
        Q = np.array([self.robot.random_configuration(rng) for _ in range(n)])
        X = np.empty((n, 9 if self.mode == "pose" else 3))
        for i, q in enumerate(Q):
            pin.framesForwardKinematics(chain.model, chain.data, q)
            M = chain.data.oMf[chain.fid]
            X[i] = pose_features(M.rotation if self.mode == "pose" else None, M.translation)
        return Q, X, self._encode(Q)

    def _encode(self, Q: np.ndarray) -> np.ndarray:
        cols = []
        for j in self.chain.joints:
            if j.kind == "prismatic":
                cols.append(Q[:, j.idx_q][:, None])
            else:
                a = (
                    Q[:, j.idx_q]
                    if j.kind == "revolute"
                    else np.arctan2(Q[:, j.idx_q + 1], Q[:, j.idx_q])
                )
                cols.append(np.stack([np.cos(a), np.sin(a)], axis=1))
        return np.hstack(cols)

    def _decode(self, y: np.ndarray, q_base: np.ndarray) -> np.ndarray:
        q = q_base.copy()
        k = 0
        for j in self.chain.joints:
            if j.kind == "prismatic":
                self.chain.set_angle(q, j, float(y[k]))
                k += 1
                continue
            a = float(np.arctan2(y[k + 1], y[k]))
            k += 2
            if j.kind == "revolute" and np.isfinite(j.lower):
                ref = self.robot.q_ref[j.idx_q]
                cands = a + 2 * np.pi * np.arange(-3, 4)
                inside = cands[(cands >= j.lower) & (cands <= j.upper)]
                pool = inside if inside.size else cands
                a = float(pool[np.argmin(np.abs(pool - ref))])
            self.chain.set_angle(q, j, a)
        return self.chain.clamp(q)

    # ------------------------------------------------------------------ training
    def train(
        self,
        samples: int = 20000,
        *,
        epochs: int = 60,
        seed: int = 0,
        progress: Callable[[int, int, float], None] | None = None,
    ) -> list[float]:
        """Sample, standardise and fit the network; returns the loss per epoch."""
        if int(samples) < 10:
            raise InvalidInputError(f"samples must be >= 10, got {samples}")
        t0 = time.perf_counter()
        _, X, Y = self.sample(int(samples), seed)
        self._xm, self._xs = X.mean(axis=0), X.std(axis=0) + 1e-9
        self._ym, self._ys = Y.mean(axis=0), Y.std(axis=0) + 1e-9
        self.net = MLP([X.shape[1], *self.hidden, Y.shape[1]], seed=seed)
        self.losses = self.net.fit(
            (X - self._xm) / self._xs,
            (Y - self._ym) / self._ys,
            epochs=int(epochs),
            seed=seed,
            batch=self.batch,
            progress=progress,
        )
        self.training_time = time.perf_counter() - t0
        return self.losses

    def save(self, path: str | Path) -> None:
        """Write the network and its scalings to ``path`` (.npz)."""
        net = self._require_net()
        layers: dict[str, Any] = {f"arr_{i}": p for i, p in enumerate(net.params)}
        np.savez(
            path,
            **layers,
            sizes=np.array(net.sizes),
            xm=self._xm,
            xs=self._xs,
            ym=self._ym,
            ys=self._ys,
            mode=np.array(self.mode),
        )

    def load(self, path: str | Path) -> None:
        """Read a network written by :meth:`save` (for the same robot, frame and mode)."""
        with np.load(path) as f:
            if str(f["mode"]) != self.mode:
                raise InvalidInputError(f"{path}: network trained for mode {str(f['mode'])!r}")
            net = MLP(f["sizes"].tolist())
            net.params = [f[f"arr_{i}"] for i in range(len(net.params))]
            self._xm, self._xs, self._ym, self._ys = f["xm"], f["xs"], f["ym"], f["ys"]
        if net.sizes[-1] != self._encode(self.robot.q_ref[None]).shape[1]:
            raise InvalidInputError(f"{path}: network outputs do not match this robot's chain")
        self.net = net

    def _require_net(self) -> MLP:
        if self.net is None:
            raise InvalidInputError("LearnedIK: the network is not trained (call train or load)")
        return self.net

    # ------------------------------------------------------------------ inference
    def predict(self, target: Target, q_base: np.ndarray | None = None) -> np.ndarray:
        """The network's configuration for ``target`` (other joints from ``q_base``)."""
        net = self._require_net()
        R = target.rotation if self.mode == "pose" else None
        if self.mode == "pose" and R is None:
            raise InvalidInputError("LearnedIK trained on poses needs a pose target")
        x = (pose_features(R, target.position) - self._xm) / self._xs
        y = net.predict(x)[0] * self._ys + self._ym
        return self._decode(y, self.robot.q_ref if q_base is None else q_base)

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        q = self.predict(target, q0)
        ep, er = self.chain.errors(q, target)
        status = "converged" if max(ep, er) <= self.tolerance else "approximate"
        return q, status, [(ep, er)], {}


class LearnedWarmStartIK(IKMethod):
    """The QP stack started from the learned prediction, then (``fallback``) from ``q0``.

    With ``fallback=True`` (default) a warm start that fails is followed by the cold solve from
    ``q0``, so the solved set contains the cold one's (``solve_ik`` is deterministic): the
    network can only add solutions and save time, and costs time where it misleads. The
    result's ``info["warm"]`` says whether the warm start alone succeeded.

    Parameters
    ----------
    learned : LearnedIK
        A trained network for the same robot and frame.
    fallback : bool
        Solve from ``q0`` when the warm start fails.
    qp_options : dict, optional
        Keyword arguments of :class:`~wbik.classic.qp_stack.QPStackIK`.
    """

    name = "learned+qp"

    def __init__(
        self,
        learned: LearnedIK,
        *,
        fallback: bool = True,
        qp_options: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(learned, LearnedIK):
            raise InvalidInputError("learned must be a LearnedIK")
        super().__init__(learned.robot, learned.frame, **kwargs)
        from wbik.classic.qp_stack import QPStackIK

        self.learned = learned
        self.fallback = bool(fallback)
        self.solves_pose = learned.solves_pose
        opts: dict[str, Any] = {"tolerance": self.tolerance, "max_iterations": self.max_iterations}
        opts.update(qp_options or {})
        self.qp = QPStackIK(learned.robot, learned.frame, **opts)

    def _solve(self, target: Target, q0: np.ndarray) -> Outcome:
        start = self.learned.predict(target, q0)
        res = self.qp.solve(target, start)
        history = [tuple(h) for h in res.history]
        warm = res.success
        if not warm and self.fallback:
            cold = self.qp.solve(target, q0)
            history += [tuple(h) for h in cold.history]
            if cold.success or sum(cold.errors) < sum(res.errors):
                res = cold
        return res.q, res.status, history, {"start": start, "warm": warm}
