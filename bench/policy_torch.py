"""PyTorch twin of grifdata's GCBC policy step, the peer of `cargo bench -p grifdata-train --bench policy_step`.

Same network, shapes, loss and optimizer as `train-policy --method gcbc --channels 32,64,128`
(crates/grifdata-train/src/policy.rs, bc/step.rs):
- goal tower h(s0, g): grif-small's image tower (grif_small_torch.ImageTower: 6 input
  channels, 4 x [conv 3x3 stride 2 pad 1, GroupNorm(8), ReLU] 16/32/64/128, average pool,
  linear 128); z = h / |h|;
- policy: 3 x [conv 3x3 stride 2 pad 1, GroupNorm(8), FiLM (1 + gamma(z), beta(z)), ReLU]
  32/64/128 on the 64x64 observation (8x8 last map), one linear map z -> [gamma, beta] per
  block, z entering scaled by sqrt(128); keypoint readout (per channel a spatial softmax and
  its expected (x, y), cell centres in [-1, 1]); head [keypoints 256, z 128, state 10] ->
  256 -> 256 -> 28 (chunk 4 x 7-D action) with ReLUs;
- MSE over the 28 outputs; global-norm clip 1.0; AdamW (lr 1e-3, weight decay 0.01 on
  matrices only) over the policy and every tower tensor, the text tower
  (grif_small_torch.TextTower, not run in a GCBC step) included with zero gradients as a
  grifdata GCBC run updates it; the logit scale clamped after the step.
Prints the parameter counts, the median step time as `STEP_MS <ms>`, and with --profile
the parts' times (tower forward, policy forward, policy backward, tower backward, optimizer).
"""
import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

from grif_small_torch import ImageTower, TextTower


class Policy(nn.Module):
    def __init__(self, cin=3, chans=(32, 64, 128), groups=8, task_dim=128, hidden=256,
                 action_dim=28, state_dim=10, side=64):
        super().__init__()
        self.convs, self.norms, self.films = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for c in chans:
            self.convs.append(nn.Conv2d(cin, c, 3, 2, 1))
            self.norms.append(nn.GroupNorm(groups, c))
            self.films.append(nn.Linear(task_dim, 2 * c))
            cin = c
            side = (side + 1) // 2
        self.task_scale = math.sqrt(task_dim)
        self.register_buffer("coord", -1 + (2 * torch.arange(side) + 1) / side)
        width = 2 * cin + task_dim + state_dim
        self.head0 = nn.Linear(width, hidden)
        self.head1 = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, action_dim)

    def forward(self, x, z, state):
        z = z * self.task_scale
        for conv, norm, film in zip(self.convs, self.norms, self.films):
            gamma, beta = film(z).chunk(2, dim=1)
            x = F.relu(norm(conv(x)) * (1 + gamma[:, :, None, None]) + beta[:, :, None, None])
        n, c, h, w = x.shape
        p = torch.softmax(x.reshape(n, c, h * w), dim=-1).reshape(n, c, h, w)
        ex = (p.sum(2) * self.coord).sum(-1)  # columns: x
        ey = (p.sum(3) * self.coord).sum(-1)  # rows: y
        keypoints = torch.stack([ex, ey], dim=-1).reshape(n, 2 * c)
        h = torch.cat([keypoints, z, state], dim=1)
        h = F.relu(self.head0(h))
        h = F.relu(self.head1(h))
        return self.out(h)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--vocab", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    image, text, policy = ImageTower(), TextTower(vocab=a.vocab), Policy()
    logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))
    params = list(policy.parameters()) + list(image.parameters()) + list(text.parameters()) + [logit_scale]
    opt = torch.optim.AdamW(
        [
            {"params": [p for p in params if p.dim() > 1], "weight_decay": 0.01},
            {"params": [p for p in params if p.dim() <= 1], "weight_decay": 0.0},
        ],
        lr=1e-3,
    )
    # Every tensor is optimized, the text tower's with zero gradients (as in grifdata).
    for p in params:
        p.grad = torch.zeros_like(p)
    n = a.batch
    obs = torch.rand(n, 3, 64, 64) * 2 - 1
    pairs = torch.rand(n, 6, 64, 64) * 2 - 1
    state = (torch.rand(n, 10) * 2 - 1) * 1.5
    actions = (torch.rand(n, 28) * 2 - 1) * 1.5

    def optimize():
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        with torch.no_grad():
            logit_scale.clamp_(math.log(0.01), math.log(100))

    times, fwd = [], []
    for step in range(3 + a.steps):
        t0 = time.perf_counter()
        z = F.normalize(image(pairs), dim=-1)
        loss = F.mse_loss(policy(obs, z, state), actions)
        t1 = time.perf_counter()
        opt.zero_grad(set_to_none=False)
        loss.backward()
        optimize()
        t2 = time.perf_counter()
        if step >= 3:
            times.append((t2 - t0) * 1e3)
            fwd.append((t1 - t0) * 1e3)
    count = lambda m: sum(p.numel() for p in m.parameters())
    nparams = sum(p.numel() for p in params)
    ms = statistics.median(times)
    print(f"pytorch   {torch.__version__}, {a.threads} threads: policy {count(policy)} parameters, towers {count(image) + count(text) + 1} ({count(image)} in the image tower), {nparams} optimized")
    print(f"pytorch   step {ms:.1f} ms (forward {statistics.median(fwd):.1f}); {1e3 / ms:.1f} steps/s (loss {loss.item():.3f})")
    if a.profile:
        profile(image, policy, obs, pairs, state, actions, opt, optimize)
    print(f"STEP_MS {ms:.3f}")


def profile(image, policy, obs, pairs, state, actions, opt, optimize):
    """The step's parts one by one: the policy's backward stops at z, the tower's starts there."""
    parts = {k: [] for k in ["tower forward", "policy forward", "policy backward", "tower backward", "optimizer"]}
    for _ in range(6):
        opt.zero_grad(set_to_none=False)
        t = [time.perf_counter()]
        u = image(pairs)
        t.append(time.perf_counter())
        z = F.normalize(u, dim=-1)
        zd = z.detach().requires_grad_()
        loss = F.mse_loss(policy(obs, zd, state), actions)
        t.append(time.perf_counter())
        loss.backward()
        t.append(time.perf_counter())
        z.backward(zd.grad)
        t.append(time.perf_counter())
        optimize()
        t.append(time.perf_counter())
        for k, a, b in zip(parts, t, t[1:]):
            parts[k].append((b - a) * 1e3)
    med = {k: statistics.median(v[1:]) for k, v in parts.items()}
    print("pytorch   profile: " + ", ".join(f"{k} {v:.1f} ms" for k, v in med.items()) + f"; sum {sum(med.values()):.1f} ms")


if __name__ == "__main__":
    main()
