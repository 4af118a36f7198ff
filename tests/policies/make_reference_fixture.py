"""Regenerate tests/policies/data/magic_reference.npz with the reference's own PyTorch code.

Not a test and not run by the suite (it needs torch and the reference checkout, neither of which
magic_mj depends on). It builds `magic.py::MAGIC` of CORE-Robotics-Lab/MAGIC at HEAD (0ad3a61) for
the four presets of the reference's train_*.sh flags, at reduced sizes (hid 16, GAT heads of the
preset with 4 or 16 features, encoder out 8, obs 12, 5 agents) so the fixture stays small; draws
its weights with the reference's own initialisation under torch.manual_seed, plus a perturbed copy
(every tensor + 0.3 N(0, 1), so biases are non-zero); runs 3 steps in float64 from the zero carry
with given Gumbel noise (F.gumbel_softmax patched to use it, otherwise torch's code); and stores
inputs, outputs (log-probs, values, h, c, graphs) and the gradients of
L = sum(w_logp * log_probs) + sum(w_value * values) over all parameters, plus torch's LeakyReLU
gradient at 0. Step 0 runs with `info = {}` (all alive, as trainer.get_episode's first step),
steps 1-2 with alive masks. Step 1's round-1 Gumbel noise leaves receivers 0 and 1 without any
edge while its round-2 noise connects them, so round 2 meets LeakyReLU at exactly 0 (pp_medium).

How to run it (a scratch venv; nothing here is installed into magic_mj's venv):
    python3 -m venv /tmp/refvenv && /tmp/refvenv/bin/pip install torch==2.13.0 "numpy<2"
    git clone https://github.com/CORE-Robotics-Lab/MAGIC /tmp/magic_ref   # HEAD 0ad3a61
    /tmp/refvenv/bin/python tests/policies/make_reference_fixture.py --reference /tmp/magic_ref
"""

from __future__ import annotations

import argparse
import io
import json
import pathlib
import sys
import types

import numpy as np

N_AGENTS, OBS_SIZE, STEPS = 5, 12, 3
SMALL = dict(hid_size=16, gat_encoder_out_size=8)
# The reference's train_*.sh flags (magic.md 1.7), model part, at the reduced sizes above.
PRESETS = {
    "pp_medium": dict(gat_num_heads=4, gat_hid_size=4, ge_num_heads=8, use_gat_encoder=True,
                      self_loop_type1=2, self_loop_type2=2, learn_second_graph=True,
                      first_gat_normalize=True, second_gat_normalize=True, n_actions=5),
    "pp_hard": dict(gat_num_heads=4, gat_hid_size=4, ge_num_heads=4, use_gat_encoder=True,
                    self_loop_type1=2, self_loop_type2=2, first_gat_normalize=True,
                    second_gat_normalize=True, message_decoder=True, n_actions=5),
    "tj": dict(gat_num_heads=4, gat_hid_size=4, first_graph_complete=True, second_graph_complete=True,
               self_loop_type1=1, self_loop_type2=1, message_decoder=True, n_actions=2),
    "grf": dict(gat_num_heads=1, gat_hid_size=16, ge_num_heads=8, use_gat_encoder=True,
                self_loop_type1=2, self_loop_type2=2, first_gat_normalize=True, second_gat_normalize=True,
                message_encoder=True, message_decoder=True, n_actions=19),
}  # fmt: skip
DEFAULTS = dict(directed=True, gat_num_heads_out=1, ge_num_heads=4, gat_encoder_normalize=False,
                use_gat_encoder=False, first_graph_complete=False, second_graph_complete=False,
                learn_second_graph=False, message_encoder=False, message_decoder=False,
                first_gat_normalize=False, second_gat_normalize=False, comm_init="uniform",
                comm_mask_zero=False)  # fmt: skip


def flags(preset: str) -> dict:
    """The MagicConfig fields of this preset's fixture (also the reference's argparse names)."""
    f = {**DEFAULTS, **SMALL, **PRESETS[preset]}
    f.pop("n_actions")
    return f


def torch_to_flax(name: str) -> str:
    """A reference parameter name -> the flax path of magic_mj's MagicPolicy ('/'-joined)."""
    mod, _, leaf = name.rpartition(".")
    if mod.startswith("sub_scheduler_mlp"):
        base, idx = mod.split(".")
        mod = f"{base}/layers_{idx}"
    mod = {"action_heads.0": "action_head/linear", "value_head": "value_head/linear"}.get(mod, mod)
    if mod == "lstm_cell":
        leaf = {"weight_ih": "kernel_ih", "weight_hh": "kernel_hh"}.get(leaf, leaf)
    elif leaf == "weight":
        leaf = "kernel"
    return f"{mod}/{leaf}"


def _to_flax_value(name: str, t) -> np.ndarray:
    a = t.detach().numpy().astype(np.float64)
    return a.T.copy() if name.endswith("weight") or name.endswith(("weight_ih", "weight_hh")) else a


def _inputs(rng, n_actions):
    # float32-representable (policy.apply takes float32 observations; the envs' are one-hots and counts)
    obs = rng.normal(size=(STEPS, N_AGENTS, OBS_SIZE)).astype(np.float32).astype(np.float64)
    alive = np.ones((STEPS, N_AGENTS))
    alive[1, 4] = 0.0  # a dead agent at step 1, two at step 2
    alive[2, [1, 3]] = 0.0
    g1 = rng.gumbel(size=(STEPS, N_AGENTS, N_AGENTS, 2))
    g2 = rng.gumbel(size=(STEPS, N_AGENTS, N_AGENTS, 2))
    g1[1, :2, :, 0], g1[1, :2, :, 1] = 50.0, -50.0  # step 1, round 1: receivers 0, 1 hear nobody
    g2[1, :2, :2, 0], g2[1, :2, :2, 1] = -50.0, 50.0  # round 2: 0 and 1 hear each other (and self)
    return dict(
        obs=obs, alive=alive, gumbel1=g1, gumbel2=g2,
        w_logp=rng.normal(size=(STEPS, N_AGENTS, n_actions)), w_value=rng.normal(size=(STEPS, N_AGENTS)),
    )  # fmt: skip


def _run(torch, model, x, noise_log):
    """3 steps of MAGIC.forward with the given noise; returns outputs and the loss."""
    outs = {k: [] for k in ("logp", "value", "h", "c")}
    h = c = torch.zeros(N_AGENTS, model.hid_size, dtype=torch.float64)
    loss = 0.0
    for t in range(STEPS):
        noise_log["queue"] = [torch.from_numpy(x["gumbel1"][t]), torch.from_numpy(x["gumbel2"][t])]
        info = {} if t == 0 else {"alive_mask": x["alive"][t].copy()}
        obs = torch.from_numpy(x["obs"][t][None])
        action_out, value, (h, c) = model([obs, (h, c)], info)
        logp = action_out[0][0]
        loss = loss + (logp * torch.from_numpy(x["w_logp"][t])).sum()
        loss = loss + (value[:, 0] * torch.from_numpy(x["w_value"][t])).sum()
        for k, v in zip(("logp", "value", "h", "c"), (logp, value[:, 0], h, c), strict=True):
            outs[k].append(v.detach().numpy().copy())
    return {k: np.stack(v) for k, v in outs.items()}, loss


def _patch_gumbel(torch, F, noise_log):
    """F.gumbel_softmax(logits, hard=True) exactly as torch writes it, with the next given noise."""

    def gumbel_softmax(logits, tau=1.0, hard=False, eps=1e-10, dim=-1):
        assert hard and tau == 1.0 and dim == -1
        gumbels = noise_log["queue"].pop(0)
        y_soft = ((logits + gumbels) / tau).softmax(dim)
        index = y_soft.max(dim, keepdim=True)[1]
        y_hard = torch.zeros_like(logits, memory_format=torch.legacy_contiguous_format).scatter_(
            dim, index, 1.0
        )
        out = y_hard - y_soft.detach() + y_soft
        noise_log["graphs"].append(out[..., 1].detach().numpy().copy())
        return out

    F.gumbel_softmax = gumbel_softmax


def build(reference: pathlib.Path) -> dict[str, np.ndarray]:
    sys.path.insert(0, str(reference))
    import torch
    import torch.nn.functional as F

    torch.set_default_dtype(torch.float64)
    from magic import MAGIC  # noqa: E402  (the reference's module)

    noise_log = {"queue": [], "graphs": []}
    _patch_gumbel(torch, F, noise_log)
    out: dict[str, np.ndarray] = {}
    for k, preset in enumerate(PRESETS):
        f = flags(preset)
        n_actions = PRESETS[preset]["n_actions"]
        args = types.SimpleNamespace(**f, nagents=N_AGENTS, obs_size=OBS_SIZE, batch_size=1,
                                     naction_heads=[n_actions])  # fmt: skip
        torch.manual_seed(k)
        model = MAGIC(args)
        rng = np.random.default_rng(100 + k)
        x = _inputs(rng, n_actions)
        out[f"{preset}/flags"] = np.array(json.dumps(f))
        for name, v in x.items():
            out[f"{preset}/{name}"] = v
        for ws in ("init", "perturbed"):
            if ws == "perturbed":
                with torch.no_grad():
                    for p in model.parameters():
                        p.add_(0.3 * torch.from_numpy(rng.normal(size=tuple(p.shape))))
            model.zero_grad()
            noise_log["graphs"] = []
            res, loss = _run(torch, model, x, noise_log)
            loss.backward()
            for name, v in res.items():
                out[f"{preset}/{ws}/out/{name}"] = v
            if noise_log["graphs"]:
                out[f"{preset}/{ws}/out/scheduled"] = np.stack(noise_log["graphs"])  # [calls, n, n]
            for name, p in model.named_parameters():
                out[f"{preset}/{ws}/params/{torch_to_flax(name)}"] = _to_flax_value(name, p)
                out[f"{preset}/{ws}/grad/{torch_to_flax(name)}"] = _to_flax_value(name, p.grad)
    x = torch.tensor([-1.5, 0.0, 0.0, 2.0, -0.0], requires_grad=True)
    w = torch.tensor([1.0, 2.0, -3.0, 0.5, 1.0])
    (torch.nn.LeakyReLU(0.2)(x) * w).sum().backward()
    out["leaky_relu/x"], out["leaky_relu/w"] = x.detach().numpy(), w.numpy()
    out["leaky_relu/grad"] = x.grad.numpy()
    out["meta/torch"] = np.array(torch.__version__)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--reference", required=True, type=pathlib.Path, help="checkout of CORE-Robotics-Lab/MAGIC"
    )
    ap.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "data" / "magic_reference.npz"
    )
    a = ap.parse_args()
    arrays = build(a.reference.resolve())
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(a.out)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1e3:.0f} kB, {len(arrays)} arrays)")


if __name__ == "__main__":
    main()
