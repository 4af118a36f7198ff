"""The forward pass of magic_mj's policies in numpy alone, for a Robotarium experiment.

This file is copied verbatim into every exported experiment (`magic-mj export-robotarium`), so it
imports numpy and nothing else. It computes, for ONE environment and one decision step, what the
Flax modules of `magic_mj.policies` compute (MAGIC and its "nocomm" variant, CommNet, IC3Net,
TarMAC-IC3Net, GA-Comm), from the same parameters stored flat as `"<module>/<param>"` arrays
(Flax layout: kernels [in, out]). Shapes: obs [n_agents, obs_size]; alive [n_agents] (0/1);
carry {"h", "c": [n_agents, hid]} (+ "gate": [n_agents] for gated methods).

Randomness comes from a numpy Generator: the hard Gumbel-softmax of MAGIC's Scheduler and of
GA-Comm's hard attention (sampled at test time as in the reference, unless the config's
`deterministic_scheduler` is "argmax" and `deterministic` is set), the IC3Net gate and the action.
`gumbel(shape)` may be passed to `forward` to inject fixed Gumbel noise (the tests do, to compare
against Flax with the same noise). Link masks and message noise (robustness studies) are not
part of a deployed policy and are not implemented.
"""

from __future__ import annotations

import math

import numpy as np

# --- elementwise pieces ------------------------------------------------------------------------


def sigmoid(x):
    # the tanh form: no overflow in exp(-x) for very negative x (1 / (1 + exp(-x)) warns there)
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def leaky_relu(x, slope):
    return np.where(x >= 0, x, slope * x)


def log_softmax(x, axis=-1):
    m = np.max(x, axis=axis, keepdims=True)
    z = x - m
    return z - np.log(np.sum(np.exp(z), axis=axis, keepdims=True))


def softmax(x, axis=-1):
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    e = np.exp(x - m)
    return e / np.sum(e, axis=axis, keepdims=True)


def one_hot(idx, n, dtype=np.float32):
    return (idx[..., None] == np.arange(n)).astype(dtype)


# --- layers ------------------------------------------------------------------------------------


class Params:
    """Flat parameter arrays `"<path>/<name>"` (float32), read by prefix."""

    def __init__(self, arrays: dict):
        self.arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}

    def __call__(self, path: str) -> np.ndarray:
        if path not in self.arrays:
            raise KeyError(f"the policy weights have no array {path!r}")
        return self.arrays[path]

    def has(self, path: str) -> bool:
        return path in self.arrays

    def linear(self, name: str, x: np.ndarray) -> np.ndarray:
        """`torch.nn.Linear` on the last axis: x @ kernel + bias."""
        return x @ self(f"{name}/kernel") + self(f"{name}/bias")

    def lstm(self, name: str, x, h, c, suffix: str = ""):
        """PyTorch LSTMCell (gate order i, f, g, o; two bias vectors) -> (h', c')."""
        gates = x @ self(f"{name}/kernel_ih{suffix}") + self(f"{name}/bias_ih{suffix}")
        gates = gates + h @ self(f"{name}/kernel_hh{suffix}") + self(f"{name}/bias_hh{suffix}")
        return lstm_gates(gates, c)


def lstm_gates(gates, c):
    i, f, g, o = np.split(gates, 4, axis=-1)
    c_new = sigmoid(f) * c + sigmoid(i) * np.tanh(g)
    return sigmoid(o) * np.tanh(c_new), c_new


def apply_self_loops(adj, self_loop_type: int):
    """The reference's rule: 0 remove, 1 force, 2 keep. adj [n, n]."""
    eye = np.eye(adj.shape[-1], dtype=adj.dtype)
    if self_loop_type == 0:
        return adj * (1.0 - eye)
    if self_loop_type == 1:
        return eye + adj * (1.0 - eye)
    return adj


def attention_weights(h, adj, a_i, a_j, self_loop_type, normalize, slope, masking):
    """att [n, n, heads] of `magic_mj.policies.gat.attention_weights`. h: [n, heads, out]."""
    adj = apply_self_loops(adj.astype(h.dtype), self_loop_type)
    coeff_i = np.einsum("nho,ho->nh", h, a_i[..., 0])
    coeff_j = np.einsum("nho,ho->nh", h, a_j[..., 0])
    e = leaky_relu(coeff_i[:, None, :] + coeff_j[None, :, :], slope)
    adj3 = adj[:, :, None]
    if masking == "multiply":
        att = softmax(e * adj3, axis=1) * adj3
    else:
        edge = adj3 > 0
        shift = np.max(np.where(edge, e, -np.inf), axis=1, keepdims=True)
        shift = np.where(np.isfinite(shift), shift, 0.0)
        num = adj3 * np.exp(np.where(edge, e - shift, np.minimum(e - shift, 30.0)))
        den = np.sum(num, axis=1, keepdims=True)
        att = num / np.where(den > 0, den, 1.0)
    if normalize:
        if self_loop_type != 1:
            att = att + 1e-15
        att = att / np.sum(att, axis=1, keepdims=True)
        att = att * adj3
    return att


def graph_attention(p: Params, name, x, adj, heads, out, self_loop_type, average, normalize, slope, masking):
    """`gat.graph_attention`: x [n, in], adj [n, n] -> [n, out] (average) or [n, heads*out]."""
    n = x.shape[0]
    h = (x @ p(f"{name}/W")).reshape(n, heads, out)
    att = attention_weights(
        h, adj, p(f"{name}/a_i"), p(f"{name}/a_j"), self_loop_type, normalize, slope, masking
    )
    y = np.einsum("ijk,jko->iko", att, h)
    y = y.mean(axis=1) if average else y.reshape(n, heads * out)
    if p.has(f"{name}/bias"):
        y = y + p(f"{name}/bias")
    return y


def hard_gumbel(logits, noise, tau: float, argmax: bool):
    """Forward value of `F.gumbel_softmax(logits, tau, hard=True)`: one-hot of the last axis."""
    del tau  # the argmax of (logits + g) / tau does not depend on tau > 0
    idx = np.argmax(logits if argmax else logits + noise, axis=-1)
    return one_hot(idx, logits.shape[-1], logits.dtype)


# --- the policy -----------------------------------------------------------------------------------


class NumpyPolicy:
    """One method's forward pass. method: "magic", "nocomm", "commnet", "ic3net", "tarmac" or
    "gacomm"; config: the policy config as a dict (dataclasses.asdict of the Flax config);
    action: {"kind": "discrete", "n_actions", "n_heads"} or {"kind": "continuous", "dim", "low",
    "high", "bound"}; weights: flat arrays (see `Params`)."""

    def __init__(self, method: str, config: dict, action: dict, weights: dict):
        forwards = {
            "magic": self._magic,
            "nocomm": self._magic,
            "commnet": self._commnet,
            "ic3net": self._commnet,
            "tarmac": self._tarmac,
            "gacomm": self._gacomm,
        }
        if method not in forwards:
            raise ValueError(f"unsupported policy method {method!r}; supported: {sorted(forwards)}")
        self.method = method
        self.cfg = dict(config)
        if method == "nocomm":
            self.cfg["comm_blocked"] = True
        self.action = dict(action)
        self.p = Params(weights)
        self._forward = forwards[method]
        self.hid = int(self.cfg["hid_size"])
        self.gated = method == "ic3net" or (method == "tarmac" and bool(self.cfg.get("ic3net_gate", True)))

    def initial_carry(self, n_agents: int) -> dict:
        z = np.zeros((n_agents, self.hid), np.float32)
        carry = {"h": z, "c": z.copy()}
        if self.gated:
            carry["gate"] = np.zeros(n_agents, np.int32)
        return carry

    def forward(self, obs, alive, carry, rng=None, deterministic=False, gumbel=None):
        """One step -> (out, new carry). out: {"dist": {"logits" [n, heads, A]} or {"mean",
        "log_std": [n, dim]}, "value": [n], "graphs": [rounds, n, n], "gate": [n] or absent}."""
        rng = np.random.default_rng() if rng is None else rng
        if gumbel is None:

            def gumbel(shape):
                return rng.gumbel(size=shape).astype(np.float32)

        obs = np.asarray(obs, np.float32)
        alive = np.asarray(alive, np.float32)
        return self._forward(obs, alive, carry, rng, bool(deterministic), gumbel)

    # --- heads ---------------------------------------------------------------------------------
    def _heads(self, feat):
        a = self.action
        if a["kind"] == "discrete":
            logits = self.p.linear("action_head/linear", feat).reshape(
                feat.shape[0], a["n_heads"], a["n_actions"]
            )
            dist = {"logits": log_softmax(logits)}
        else:
            mean = self.p.linear("action_head/mean", feat)
            dist = {"mean": mean, "log_std": np.broadcast_to(self.p("action_head/log_std"), mean.shape)}
        value = self.p.linear("value_head/linear", feat)[..., 0]
        return dist, value

    def _gate(self, h, rng, deterministic):
        logits = log_softmax(self.p.linear("gate_head", h))
        if deterministic:
            return np.argmax(logits, axis=-1).astype(np.int32)
        return sample_categorical(logits, rng).astype(np.int32)

    def act(self, out, rng=None, deterministic=False):
        """The action [n_agents] (discrete, one head), [n_agents, heads] or [n_agents, dim]:
        argmax / bounded mean when deterministic, else a sample (heads.sample / heads.mode)."""
        rng = np.random.default_rng() if rng is None else rng
        a, dist = self.action, out["dist"]
        if a["kind"] == "discrete":
            logits = dist["logits"]
            idx = np.argmax(logits, axis=-1) if deterministic else sample_categorical(logits, rng)
            idx = idx.astype(np.int32)
            return idx[:, 0] if a["n_heads"] == 1 else idx
        u = dist["mean"]
        if not deterministic:
            u = u + np.exp(dist["log_std"]) * rng.standard_normal(u.shape).astype(np.float32)
        lo, hi = float(a["low"]), float(a["high"])
        if a.get("bound", "tanh") == "clip":
            return np.clip(u, lo, hi)
        return 0.5 * (hi + lo) + 0.5 * (hi - lo) * np.tanh(u)

    # --- MAGIC ---------------------------------------------------------------------------------
    def _magic(self, obs, alive, carry, rng, deterministic, gumbel):
        cfg, p = self.cfg, self.p
        gat_kw = {
            "slope": cfg["negative_slope"],
            "masking": "paper" if cfg["variant"] == "paper" else "multiply",
        }
        paper = cfg["variant"] == "paper"
        x = p.linear("obs_encoder", obs)
        h, c = p.lstm("lstm_cell", x, carry["h"], carry["c"])
        mask = alive * (0.0 if cfg["comm_blocked"] else 1.0)
        pair = mask[:, None] * mask[None, :]
        comm = p.linear("message_encoder", h) if cfg["message_encoder"] else h
        comm = comm * mask[:, None]
        comm_ori = comm
        argmax = deterministic and cfg["deterministic_scheduler"] == "argmax"
        encoded = []

        def encode():
            if not encoded:
                if cfg["use_gat_encoder"]:
                    e = graph_attention(
                        p, "gat_encoder", comm_ori, pair, cfg["ge_num_heads"], cfg["gat_encoder_out_size"], 1, True,
                        cfg["gat_encoder_normalize"], **gat_kw,
                    )  # fmt: skip
                    encoded.append(elu(e) if paper else e)
                else:
                    encoded.append(comm_ori)
            return encoded[0]

        def schedule(name):
            e = encode()
            n, d = e.shape
            xx = np.concatenate(
                [np.broadcast_to(e[:, None], (n, n, d)), np.broadcast_to(e[None], (n, n, d))], -1
            )
            logits = (
                self._mlp(name, xx)
                if cfg["directed"]
                else 0.5 * self._mlp(name, xx) + 0.5 * self._mlp(name, np.swapaxes(xx, 0, 1))
            )
            noise = None if argmax else gumbel(logits.shape)
            return hard_gumbel(logits, noise, cfg["gumbel_tau"], argmax)[..., 1] * pair

        adj1 = pair if cfg["first_graph_complete"] else schedule("sub_scheduler_mlp1")
        comm = graph_attention(
            p, "sub_processor1", comm, adj1, cfg["gat_num_heads"], cfg["gat_hid_size"], cfg["self_loop_type1"], False,
            cfg["first_gat_normalize"], **gat_kw,
        )  # fmt: skip
        comm = elu(comm)
        if cfg["learn_second_graph"] and not cfg["second_graph_complete"]:
            adj2 = schedule("sub_scheduler_mlp2")
        else:
            adj2 = pair if cfg["second_graph_complete"] else adj1
        comm = graph_attention(
            p, "sub_processor2", comm, adj2, cfg["gat_num_heads_out"], self.hid, cfg["self_loop_type2"], True,
            cfg["second_gat_normalize"], **gat_kw,
        )  # fmt: skip
        if paper:
            comm = elu(comm)
        comm = comm * mask[:, None]
        if cfg["message_decoder"]:
            comm = p.linear("message_decoder", comm)
        dist, value = self._heads(np.concatenate([h, comm], axis=-1))
        out = {"dist": dist, "value": value, "graphs": np.stack([adj1, adj2]).astype(np.float32)}
        return out, {"h": h, "c": c}

    def _mlp(self, name, x):
        x = np.maximum(self.p.linear(f"{name}/layers_0", x), 0.0)
        x = np.maximum(self.p.linear(f"{name}/layers_2", x), 0.0)
        return self.p.linear(f"{name}/layers_4", x)

    # --- CommNet / IC3Net ----------------------------------------------------------------------
    def _c_module(self, i: int) -> str:
        return "C_module" if self.cfg.get("share_weights") else f"C_modules_{i}"

    def _gated_inputs(self, obs, alive, carry):
        """CommNet / IC3Net / TarMAC's start: (encoded obs, h, c, who may talk [n]: alive, not
        blocked, gate open)."""
        mask = alive * (0.0 if self.cfg["comm_blocked"] else 1.0)
        if self.gated:
            mask = mask * carry["gate"].astype(np.float32)
        return self.p.linear("encoder", obs), carry["h"], carry["c"], mask

    def _commnet(self, obs, alive, carry, rng, deterministic, gumbel):
        cfg, p = self.cfg, self.p
        n = obs.shape[0]
        x, h, c, mask = self._gated_inputs(obs, alive, carry)
        graph = (1.0 - np.eye(n, dtype=np.float32)) * mask[:, None] * mask[None, :]
        n_alive = alive.sum()
        for i in range(cfg["comm_passes"]):
            s = graph @ h
            if cfg["comm_mode"] == "avg" and n_alive > 1:
                s = s / max(n_alive - 1.0, 1.0)
            h, c = p.lstm("f_module", x + p.linear(self._c_module(i), s), h, c)
        return self._gated_out(h, c, graph, n, rng, deterministic, bool(cfg.get("comm_action_one")))

    def _gated_out(self, h, c, graph, n, rng, deterministic, comm_action_one):
        dist, value = self._heads(h)
        out = {
            "dist": dist,
            "value": value,
            "graphs": np.broadcast_to(graph, (self.cfg["comm_passes"], n, n)),
        }
        carry = {"h": h, "c": c}
        if self.gated:
            gate = self._gate(h, rng, deterministic)
            out["gate"] = gate
            carry["gate"] = np.ones_like(gate) if comm_action_one else gate
        return out, carry

    # --- TarMAC-IC3Net -------------------------------------------------------------------------
    def _tarmac(self, obs, alive, carry, rng, deterministic, gumbel):
        cfg, p = self.cfg, self.p
        n = obs.shape[0]
        x, h, c, sender = self._gated_inputs(obs, alive, carry)
        allowed = np.broadcast_to(sender[None, :], (n, n))
        for i in range(cfg["comm_passes"]):
            q, k, v = p.linear("state2query", h), p.linear("state2key", h), p.linear("state2value", h)
            scores = np.where(allowed == 0, -1e9, (q @ k.T) / math.sqrt(self.hid))
            att = softmax(scores, axis=-1) * allowed
            m = (att @ v) * alive[:, None]
            h, c = p.lstm("f_module", x + p.linear(self._c_module(i), m), h, c)
        return self._gated_out(
            h, c, allowed * alive[:, None], n, rng, deterministic, bool(cfg.get("comm_action_one"))
        )

    # --- GA-Comm -------------------------------------------------------------------------------
    def _gacomm(self, obs, alive, carry, rng, deterministic, gumbel):
        cfg, p = self.cfg, self.p
        n, hid = obs.shape[0], self.hid
        x = p.linear("encoder", obs)
        h, c = p.lstm("f_module", x, carry["h"], carry["c"])
        mask = alive * (0.0 if cfg["comm_blocked"] else 1.0)
        off = 1.0 - np.eye(n, dtype=np.float32)
        pair = off * mask[:, None] * mask[None, :]
        if cfg["comm_action_one"]:
            hard = pair
        else:
            pairs = np.concatenate(
                [np.broadcast_to(h[:, None], (n, n, hid)), np.broadcast_to(h[None], (n, n, hid))], -1
            )
            seq = self._bilstm(pairs, (off * mask[None, :]) > 0)
            logits = p.linear("hard_attn_linear", seq)
            argmax = deterministic and cfg["deterministic_scheduler"] == "argmax"
            noise = None if argmax else gumbel(logits.shape)
            hard = hard_gumbel(logits, noise, cfg["gumbel_tau"], argmax)[..., 1] * pair
        q, k = p.linear("wq", h), p.linear("wk", h)
        scores = (q @ k.T) / math.sqrt(cfg["qk_hid_size"])
        if n == 1:
            w = np.zeros_like(scores)
        else:
            w = softmax(np.where(off > 0, scores * hard, -np.inf), axis=-1) * hard
        m = (w @ (h * mask[:, None])) * mask[:, None]
        dist, value = self._heads(np.concatenate([h, m], axis=-1))
        return {"dist": dist, "value": value, "graphs": hard[None].astype(np.float32)}, {"h": h, "c": c}

    def _bilstm(self, xs, valid):
        """`gacomm.MaskedBiLSTM`: xs [B, T, in], valid [B, T] -> [B, T, 2 * 2hid]; masked steps carry
        the state through."""
        b, t_len = xs.shape[:2]
        hid2 = 2 * self.hid
        outs = []
        for suffix, steps in (("_l0", range(t_len)), ("_l0_reverse", range(t_len - 1, -1, -1))):
            p = self.p
            proj = xs @ p(f"hard_attn_lstm/kernel_ih{suffix}") + (
                p(f"hard_attn_lstm/bias_ih{suffix}") + p(f"hard_attn_lstm/bias_hh{suffix}")
            )
            k_hh = p(f"hard_attn_lstm/kernel_hh{suffix}")
            h = np.zeros((b, hid2), np.float32)
            c = np.zeros((b, hid2), np.float32)
            hs = np.zeros((b, t_len, hid2), np.float32)
            for t in steps:  # the sequence of senders (a handful of robots), not a batch axis
                h_new, c_new = lstm_gates(proj[:, t] + h @ k_hh, c)
                v = valid[:, t][:, None]
                h, c = np.where(v, h_new, h), np.where(v, c_new, c)
                hs[:, t] = h
            outs.append(hs)
        return np.concatenate(outs, axis=-1)


def sample_categorical(logits, rng):
    """One sample per row of the last axis of log-probabilities (Gumbel-max)."""
    g = rng.gumbel(size=logits.shape)
    return np.argmax(logits + g, axis=-1)


def flatten_params(tree, prefix: str = "") -> dict:
    """A nested dict of arrays -> {"a/b/c": array} (the exported weights.npy holds them flat, CONFIG["weights"] their layout)."""
    out = {}
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if hasattr(v, "items"):
            out.update(flatten_params(v, key))
        else:
            out[key] = np.asarray(v, np.float32)
    return out
