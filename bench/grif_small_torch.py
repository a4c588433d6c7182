"""PyTorch twin of grifdata's grif-small, the peer of `cargo bench -p grifdata-train --bench step`.

Same architecture, shapes and loss as crates/grifdata-train/src/model.rs: image tower
4 x [conv 3x3 stride 2, GroupNorm(8), ReLU] 6->16->32->64->128, average pool, linear 128;
text tower token + learned position embedding (vocab 2000, 16 tokens, d 128), 2 pre-norm
encoder layers (4 heads, ff 256, tanh GELU), mean pool over real tokens, linear 128;
multi-positive symmetric InfoNCE with a learnable logit scale; AdamW. Prints the median
step time as `STEP_MS <ms>`.
"""
import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class ImageTower(nn.Module):
    def __init__(self, cin=6, chans=(16, 32, 64, 128), embed=128):
        super().__init__()
        layers = []
        for c in chans:
            layers += [nn.Conv2d(cin, c, 3, 2, 1), nn.GroupNorm(8, c), nn.ReLU()]
            cin = c
        self.body = nn.Sequential(*layers)
        self.proj = nn.Linear(cin, embed)

    def forward(self, x):
        return self.proj(self.body(x).mean(dim=(2, 3)))


class Layer(nn.Module):
    def __init__(self, d=128, heads=4, ff=256):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ff1, self.ff2 = nn.Linear(d, ff), nn.Linear(ff, d)

    def forward(self, x, pad):
        h = self.ln1(x)
        x = x + self.attn(h, h, h, key_padding_mask=pad, need_weights=False)[0]
        return x + self.ff2(F.gelu(self.ff1(self.ln2(x)), approximate="tanh"))


class TextTower(nn.Module):
    def __init__(self, vocab=2000, max_len=16, d=128, layers=2, embed=128):
        super().__init__()
        self.token = nn.Embedding(vocab, d)
        self.position = nn.Parameter(torch.randn(max_len, d) * 0.02)
        self.layers = nn.ModuleList([Layer(d) for _ in range(layers)])
        self.proj = nn.Linear(d, embed)

    def forward(self, tokens, lens):
        L = tokens.shape[1]
        valid = torch.arange(L)[None, :] < lens[:, None]
        x = self.token(tokens) + self.position[None, :L]
        for layer in self.layers:
            x = layer(x, ~valid)
        w = valid.float()[..., None]
        return self.proj((x * w).sum(1) / w.sum(1))


def info_nce(t, v, classes, logit_scale):
    t, v = F.normalize(t, dim=-1), F.normalize(v, dim=-1)
    logits = logit_scale.exp() * t @ v.T
    y = (classes[:, None] == classes[None, :]).float()
    y = y / y.sum(1, keepdim=True)
    return 0.5 * (F.cross_entropy(logits, y) + F.cross_entropy(logits.T, y.T))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    image, text = ImageTower(), TextTower()
    logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))
    params = list(image.parameters()) + list(text.parameters()) + [logit_scale]
    opt = torch.optim.AdamW(params, lr=1e-3, weight_decay=0.01)
    n = a.batch
    x = torch.rand(n, 6, 64, 64) * 2 - 1
    tokens = torch.randint(0, 2000, (n, 16))
    lens = torch.randint(8, 17, (n,))
    classes = torch.arange(n) // 2
    times, fwd = [], []
    for step in range(3 + a.steps):
        t0 = time.perf_counter()
        loss = info_nce(text(tokens, lens), image(x), classes, logit_scale)
        t1 = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        with torch.no_grad():
            logit_scale.clamp_(math.log(0.01), math.log(100))
        t2 = time.perf_counter()
        if step >= 3:
            times.append((t2 - t0) * 1e3)
            fwd.append((t1 - t0) * 1e3)
    nparams = sum(p.numel() for p in params)
    ms = statistics.median(times)
    print(f"pytorch   {torch.__version__}, {a.threads} threads, {nparams} parameters: step {ms:.1f} ms (forward {statistics.median(fwd):.1f}); {1e3 / ms:.1f} steps/s")
    print(f"STEP_MS {ms:.3f}")


if __name__ == "__main__":
    main()
