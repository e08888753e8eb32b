"""PyTorch CPU reference for the TD3+BC benchmark: the same networks and update as minav-rl
(actor [s, g] -> H -> H -> 3 tanh, twin critics [s, g, a] -> H -> H -> H -> 1, two Adams for
the critics and one for the actor, actor every second step, Polyak targets), d = 384, batch 256.
Prints one JSON line per width with updates per second (median of 5 timed runs)."""
import argparse
import copy
import json
import time

import torch

p = argparse.ArgumentParser()
p.add_argument("--threads", type=int, default=2)
p.add_argument("--updates", type=int, default=20)
a = p.parse_args()
torch.set_num_threads(a.threads)
D, B = 384, 256


def mlp(sizes, tanh):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    if tanh:
        layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers)


for H in [512, 256]:
    torch.manual_seed(0)
    actor, c1, c2 = mlp([5 * D, H, H, 3], True), mlp([5 * D + 3, H, H, H, 1], False), mlp([5 * D + 3, H, H, H, 1], False)
    at, c1t, c2t = copy.deepcopy(actor), copy.deepcopy(c1), copy.deepcopy(c2)
    oa, o1, o2 = (torch.optim.Adam(n.parameters(), lr=3e-4) for n in (actor, c1, c2))
    s, s2 = torch.rand(B, 4 * D) * 2 - 1, torch.rand(B, 4 * D) * 2 - 1
    g, ga = torch.rand(B, D) * 2 - 1, torch.rand(B, D) * 2 - 1
    act, r, term = torch.rand(B, 3) * 2 - 1, torch.zeros(B, 1), torch.zeros(B, 1)
    it = [0]

    def update():
        it[0] += 1
        with torch.no_grad():
            eps = (torch.randn(B, 3) * 0.2).clamp(-0.5, 0.5)
            a2 = (at(torch.cat([s2, g], 1)) + eps).clamp(-1, 1)
            x2 = torch.cat([s2, g, a2], 1)
            y = r + 0.99 * (1 - term) * torch.min(c1t(x2), c2t(x2))
        x = torch.cat([s, g, act], 1)
        loss = torch.nn.functional.mse_loss(c1(x), y) + torch.nn.functional.mse_loss(c2(x), y)
        o1.zero_grad(); o2.zero_grad(); loss.backward(); o1.step(); o2.step()
        if it[0] % 2 == 0:
            pi = actor(torch.cat([s, ga], 1))
            q = c1(torch.cat([s, ga, pi], 1))
            lam = 2.5 / q.abs().mean().detach()
            al = -lam * q.mean() + torch.nn.functional.mse_loss(pi, act)
            oa.zero_grad(); al.backward(); oa.step()
            with torch.no_grad():
                for net, tgt in ((c1, c1t), (c2, c2t), (actor, at)):
                    for p_, tp in zip(net.parameters(), tgt.parameters()):
                        tp.mul_(0.995).add_(0.005 * p_)

    for _ in range(4):
        update()
    rates = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(a.updates):
            update()
        rates.append(a.updates / (time.perf_counter() - t))
    rates.sort()
    print(json.dumps({"impl": "pytorch", "hidden": H, "d": D, "batch": B, "threads": a.threads, "torch": torch.__version__,
                      "updates_per_s": round(rates[2], 2), "min": round(rates[0], 2), "max": round(rates[4], 2)}))
