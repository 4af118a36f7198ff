"""Hand-written NumPy float64 transcriptions of the reference PyTorch code (CORE-Robotics-Lab/MAGIC),
written loop-by-loop as the reference writes them, to check the JAX port against."""

from __future__ import annotations

import numpy as np


def leaky_relu(x, slope=0.2):
    return np.where(x > 0, x, slope * x)


def softmax(x, axis):
    z = x - x.max(axis=axis, keepdims=True)
    ez = np.exp(z)
    return ez / ez.sum(axis=axis, keepdims=True)


def gat(x, adj, W, a_i, a_j, bias, *, heads, out, self_loop_type, average, normalize, slope=0.2):
    """`gnn_layers.py::GraphAttention.forward`, literally (a_i, a_j: [heads, out, 1])."""
    x, adj, W = (np.asarray(v, np.float64) for v in (x, adj, W))
    a_i, a_j = np.asarray(a_i, np.float64), np.asarray(a_j, np.float64)
    n = x.shape[0]
    h = (x @ W).reshape(n, heads, out)
    eye = np.eye(n)
    if self_loop_type == 0:
        adj = adj * (np.ones((n, n)) - eye)
    elif self_loop_type == 1:
        adj = eye + adj * (np.ones((n, n)) - eye)
    e = []
    for k in range(heads):
        coeff_i = h[:, k, :] @ a_i[k]  # [n, 1]
        coeff_j = h[:, k, :] @ a_j[k]
        coeff = np.broadcast_to(coeff_i, (n, n)) + np.broadcast_to(coeff_j.T, (n, n))
        e.append(coeff[:, :, None])
    e = leaky_relu(np.concatenate(e, axis=-1), slope)
    adj3 = np.broadcast_to(adj[:, :, None], (n, n, heads))
    attention = softmax(e * adj3, axis=1)
    attention = attention * adj3
    if normalize:
        if self_loop_type != 1:
            attention = attention + 1e-15
        attention = attention / attention.sum(axis=1)[:, None, :]
        attention = attention * adj3
    outs = [attention[:, :, k] @ h[:, k, :] for k in range(heads)]
    o = np.mean(np.stack(outs, axis=-1), axis=-1) if average else np.concatenate(outs, axis=-1)
    if bias is not None:
        o = o + np.asarray(bias, np.float64)
    return o


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def lstm_cell(x, h, c, k_ih, k_hh, b_ih, b_hh):
    """torch.nn.LSTMCell: gates = x W_ih^T + b_ih + h W_hh^T + b_hh, chunks (i, f, g, o).
    Kernels here are [in, 4*hid] (W^T)."""
    gates = x @ k_ih + b_ih + h @ k_hh + b_hh
    hid = h.shape[-1]
    i, f, g, o = (gates[:, q * hid : (q + 1) * hid] for q in range(4))
    c2 = sigmoid(f) * c + sigmoid(i) * np.tanh(g)
    return sigmoid(o) * np.tanh(c2), c2


def linear(p, x):
    return x @ np.asarray(p["kernel"], np.float64) + np.asarray(p["bias"], np.float64)


def elu(x):
    return np.where(x > 0, x, np.exp(np.minimum(x, 0)) - 1.0)


def log_softmax(x, axis=-1):
    z = x - x.max(axis=axis, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=axis, keepdims=True))


def _np(tree):
    if isinstance(tree, dict):
        return {k: _np(v) for k, v in tree.items()}
    return np.asarray(tree, np.float64)


def magic_forward(cfg, params, obs, alive, h, c, gumbel1, gumbel2):
    """`magic.py::MAGIC.forward` for one env (agent_mask = alive), with the Gumbel noise given.
    Returns (log_probs [n, n_actions], value [n], h, c, adj1, adj2)."""
    p = _np(params)
    obs, alive = np.asarray(obs, np.float64), np.asarray(alive, np.float64)
    h, c = np.asarray(h, np.float64), np.asarray(c, np.float64)
    n = obs.shape[0]
    agent_mask = alive.reshape(n, 1) * (0.0 if cfg.comm_blocked else 1.0)

    def complete():
        return np.ones((n, n)) * agent_mask.T * agent_mask  # [i, j] = mask_j * mask_i

    def mlp(q, x):
        x = np.maximum(linear(q["layers_0"], x), 0)
        x = np.maximum(linear(q["layers_2"], x), 0)
        return linear(q["layers_4"], x)

    def sub_scheduler(q, hs, g):
        hid = hs.shape[-1]
        x = np.concatenate([np.tile(hs, (1, n)).reshape(n * n, -1), np.tile(hs, (n, 1))], axis=1).reshape(
            n, n, 2 * hid
        )
        logits = mlp(q, x) if cfg.directed else 0.5 * mlp(q, x) + 0.5 * mlp(q, x.transpose(1, 0, 2))
        y = softmax(logits + g, axis=-1)
        hard = (y == y.max(-1, keepdims=True)).astype(np.float64)
        return hard[:, :, 1] * agent_mask.T * agent_mask

    def gat_p(q, x, adj, heads, out, slt, average, normalize):
        return gat(
            x,
            adj,
            q["W"],
            q["a_i"],
            q["a_j"],
            q["bias"],
            heads=heads,
            out=out,
            self_loop_type=slt,
            average=average,
            normalize=normalize,
            slope=cfg.negative_slope,
        )

    enc = linear(p["obs_encoder"], obs)
    lc = p["lstm_cell"]
    h, c = lstm_cell(enc, h, c, lc["kernel_ih"], lc["kernel_hh"], lc["bias_ih"], lc["bias_hh"])
    comm = h
    if cfg.message_encoder:
        comm = linear(p["message_encoder"], comm)
    comm = comm * agent_mask
    comm_ori = comm.copy()
    enc1 = None
    if not cfg.first_graph_complete:
        if cfg.use_gat_encoder:
            enc1 = gat_p(
                p["gat_encoder"],
                comm,
                complete(),
                cfg.ge_num_heads,
                cfg.gat_encoder_out_size,
                1,
                True,
                cfg.gat_encoder_normalize,
            )
            adj1 = sub_scheduler(p["sub_scheduler_mlp1"], enc1, gumbel1)
        else:
            adj1 = sub_scheduler(p["sub_scheduler_mlp1"], comm, gumbel1)
    else:
        adj1 = complete()
    comm = elu(
        gat_p(
            p["sub_processor1"],
            comm,
            adj1,
            cfg.gat_num_heads,
            cfg.gat_hid_size,
            cfg.self_loop_type1,
            False,
            cfg.first_gat_normalize,
        )
    )
    if cfg.learn_second_graph and not cfg.second_graph_complete:
        if cfg.use_gat_encoder:
            if enc1 is None:
                enc1 = gat_p(
                    p["gat_encoder"],
                    comm_ori,
                    complete(),
                    cfg.ge_num_heads,
                    cfg.gat_encoder_out_size,
                    1,
                    True,
                    cfg.gat_encoder_normalize,
                )
            adj2 = sub_scheduler(p["sub_scheduler_mlp2"], enc1, gumbel2)
        else:
            adj2 = sub_scheduler(p["sub_scheduler_mlp2"], comm_ori, gumbel2)
    elif not cfg.second_graph_complete:
        adj2 = adj1
    else:
        adj2 = complete()
    comm = gat_p(
        p["sub_processor2"],
        comm,
        adj2,
        cfg.gat_num_heads_out,
        cfg.hid_size,
        cfg.self_loop_type2,
        True,
        cfg.second_gat_normalize,
    )
    comm = comm * agent_mask
    if cfg.message_decoder:
        comm = linear(p["message_decoder"], comm)
    feat = np.concatenate([h, comm], axis=-1)
    value = linear(p["value_head"]["linear"], feat)[:, 0]
    logp = log_softmax(linear(p["action_head"]["linear"], feat))
    return logp, value, h, c, adj1, adj2
