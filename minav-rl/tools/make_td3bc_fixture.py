"""Writes minav-rl/testdata/td3bc_fixture.safetensors: a tiny goal-conditioned TD3+BC in PyTorch,
its initial weights, a fixed batch and fixed target noise, and the weights and losses after four
updates, computed exactly as sfujim/TD3_BC does (critic every step, actor and Polyak targets
every second step), with minav's input layout: actor [s, g], critics [s, g, a], inputs normalised
per embedding dimension.

    python minav-rl/tools/make_td3bc_fixture.py   # from the repository root (torch, safetensors)

Deterministic: the same seed and versions give the same file.
"""
import copy
import json
import os
import pathlib
import sys

# safetensors' header order follows Python's string hashing: fix it so the file is byte-stable.
if os.environ.get("PYTHONHASHSEED") != "0":
    os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, "PYTHONHASHSEED": "0"})

import torch
from safetensors.torch import save_file

torch.manual_seed(0)
torch.set_default_dtype(torch.float32)
D, K, H, B, STEPS = 4, 4, 8, 5, 4
CFG = dict(hidden=H, gamma=0.99, tau=0.005, policy_noise=0.2, noise_clip=0.5, policy_freq=2, alpha=2.5, lr=3e-4)


def mlp(sizes, tanh):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    if tanh:
        layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers)


actor = mlp([5 * D, H, H, 3], True)
critic1 = mlp([5 * D + 3, H, H, H, 1], False)
critic2 = mlp([5 * D + 3, H, H, H, 1], False)
actor_t, critic1_t, critic2_t = copy.deepcopy(actor), copy.deepcopy(critic1), copy.deepcopy(critic2)
opt_a = torch.optim.Adam(actor.parameters(), lr=CFG["lr"])
opt_c1 = torch.optim.Adam(critic1.parameters(), lr=CFG["lr"])
opt_c2 = torch.optim.Adam(critic2.parameters(), lr=CFG["lr"])

mean = torch.randn(D) * 0.3
std = torch.rand(D) + 0.5
batch = {
    "states": torch.randn(B, K * D),
    "next_states": torch.randn(B, K * D),
    "goals": torch.randn(B, D),
    "actor_goals": torch.randn(B, D),
    "actions": torch.rand(B, 3) * 2 - 1,
    "rewards": torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0]),
    "terminated": torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0]),
}
noise = torch.randn(STEPS, B, 3)


def norm(x):
    return ((x.reshape(x.shape[0], -1, D) - mean) / std).reshape(x.shape[0], -1)


def nets():
    return {"actor": actor, "actor_target": actor_t, "critic1": critic1, "critic2": critic2,
            "critic1_target": critic1_t, "critic2_target": critic2_t}


out = {}
for prefix, net in nets().items():
    for k, v in net.state_dict().items():
        out[f"init.{prefix}.{k}"] = v.clone()
out["init.normalizer.mean"] = mean
out["init.normalizer.std"] = std
for k, v in batch.items():
    out[f"batch.{k}"] = v
out["noise"] = noise

s, s2, gc, ga = norm(batch["states"]), norm(batch["next_states"]), norm(batch["goals"]), norm(batch["actor_goals"])
a, r, term = batch["actions"], batch["rewards"].unsqueeze(1), batch["terminated"].unsqueeze(1)
critic_losses, actor_losses = [], []
for it in range(1, STEPS + 1):
    with torch.no_grad():
        eps = (noise[it - 1] * CFG["policy_noise"]).clamp(-CFG["noise_clip"], CFG["noise_clip"])
        a2 = (actor_t(torch.cat([s2, gc], 1)) + eps).clamp(-1, 1)
        x2 = torch.cat([s2, gc, a2], 1)
        y = r + CFG["gamma"] * (1 - term) * torch.min(critic1_t(x2), critic2_t(x2))
    x = torch.cat([s, gc, a], 1)
    q1, q2 = critic1(x), critic2(x)
    loss = torch.nn.functional.mse_loss(q1, y) + torch.nn.functional.mse_loss(q2, y)
    opt_c1.zero_grad()
    opt_c2.zero_grad()
    loss.backward()
    opt_c1.step()
    opt_c2.step()
    critic_losses.append(loss.item())
    if it % CFG["policy_freq"] == 0:
        pi = actor(torch.cat([s, ga], 1))
        q = critic1(torch.cat([s, ga, pi], 1))
        lmbda = CFG["alpha"] / q.abs().mean().detach()
        actor_loss = -lmbda * q.mean() + torch.nn.functional.mse_loss(pi, a)
        opt_a.zero_grad()
        actor_loss.backward()
        opt_a.step()
        actor_losses.append(actor_loss.item())
        with torch.no_grad():
            for net, tgt in [(critic1, critic1_t), (critic2, critic2_t), (actor, actor_t)]:
                for p, tp in zip(net.parameters(), tgt.parameters()):
                    tp.mul_(1 - CFG["tau"]).add_(CFG["tau"] * p)
    else:
        actor_losses.append(float("nan"))

for prefix, net in nets().items():
    for k, v in net.state_dict().items():
        out[f"expected.{prefix}.{k}"] = v.clone()
# One FQE update (d3rlpy's FQE: MSE to r + gamma (1 - terminated) Q'(s', pi(s'), g), Adam lr 1e-4)
# on the same batch, with the policy's next-state actions given.
fqe = mlp([5 * D + 3, H, H, H, 1], False)
fqe_t = copy.deepcopy(fqe)
for k, v in fqe.state_dict().items():
    out[f"fqe.init.{k}"] = v.clone()
next_actions = torch.rand(B, 3) * 2 - 1
out["fqe.next_actions"] = next_actions
opt_f = torch.optim.Adam(fqe.parameters(), lr=1e-4)
with torch.no_grad():
    yf = r + CFG["gamma"] * (1 - term) * fqe_t(torch.cat([s2, gc, next_actions], 1))
fqe_loss = torch.nn.functional.mse_loss(fqe(torch.cat([s, gc, a], 1)), yf)
opt_f.zero_grad()
fqe_loss.backward()
opt_f.step()
for k, v in fqe.state_dict().items():
    out[f"fqe.expected.{k}"] = v.clone()
out["fqe.expected.loss"] = torch.tensor([fqe_loss.item()])
out["expected.critic_loss"] = torch.tensor(critic_losses)
out["expected.actor_loss"] = torch.tensor(actor_losses)
path = pathlib.Path(__file__).resolve().parent.parent / "testdata" / "td3bc_fixture.safetensors"
meta = {"config": json.dumps(CFG), "dims": json.dumps(dict(d=D, stack=K, batch=B, steps=STEPS)),
        "torch": torch.__version__, "command": "python minav-rl/tools/make_td3bc_fixture.py"}
save_file({k: v.contiguous() for k, v in out.items()}, str(path), metadata=meta)
print(f"wrote {path} ({path.stat().st_size} bytes), torch {torch.__version__}")
