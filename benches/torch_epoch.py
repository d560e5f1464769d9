#!/usr/bin/env python3
"""An independent PyTorch (CPU) implementation of one cDIAYN epoch on 2dNav, as strata runs it
(../shared/docs/method.md; configs/nav2d-thesis.toml): the reference `benches/learner-vs-torch`
times strata against. Not part of strata, never imported by it.

One epoch: collect M transitions with one environment (a policy forward per step; a new skill
z ~ U(-1,1)^d and a reset every T steps; the policy and discriminator see x = s - s0), then
`disc_steps` discriminator minibatches from the FIFO of the last 1000 transitions, then
`sac_steps` SAC updates, each on a replay minibatch relabelled with the thesis reward (L prior
samples). SAC as strata's learner/src/sac.rs: twin critics and Polyak targets, the tanh-Gaussian
actor with CleanRL's log-std squashing, the linear alpha schedule, Adam everywhere.

usage: torch_epoch.py [--hidden 128 --batch 128 ...] [--threads N] [--epochs N]
Prints JSON: the median epoch and phase times over the epochs after the first.
"""

import argparse
import json
import math
import statistics
import time

import torch
from torch import nn


def mlp(sizes):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i + 2 < len(sizes):
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Policy(nn.Module):
    def __init__(self, inputs, actions, hidden, log_std_min=-5.0, log_std_max=2.0):
        super().__init__()
        self.net = mlp([inputs, *hidden, 2 * actions])
        self.actions = actions
        self.lo, self.hi = log_std_min, log_std_max

    def sample(self, x, eps):
        out = self.net(x)
        mean, raw = out[:, : self.actions], out[:, self.actions :]
        log_std = self.lo + 0.5 * (self.hi - self.lo) * (torch.tanh(raw) + 1.0)
        u = mean + log_std.exp() * eps
        a = torch.tanh(u)
        gauss = -0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        log_one_minus_a2 = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
        return a, (gauss - log_one_minus_a2).sum(-1)


class Fifo:
    def __init__(self, capacity, widths):
        self.capacity = capacity
        self.data = {k: torch.zeros(capacity, w) for k, w in widths.items()}
        self.size = self.next = 0

    def push(self, rows):
        n = next(iter(rows.values())).shape[0]
        idx = (self.next + torch.arange(n)) % self.capacity
        for k, v in rows.items():
            self.data[k][idx] = v
        self.next = (self.next + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n, gen):
        idx = torch.randint(0, self.size, (n,), generator=gen)
        return {k: v[idx] for k, v in self.data.items()}


Z_CLIP = 1.0 - 1e-6


def squash_terms(z):
    c = z.clamp(-Z_CLIP, Z_CLIP)
    return torch.atanh(c), torch.log1p(-c * c).sum(-1)


def log_q(mu, z, sigma):
    u, log_jac = squash_terms(z)
    d = z.shape[-1]
    quad = ((u - mu) / sigma).pow(2).sum(-1)
    return -0.5 * quad - d * (math.log(sigma) + 0.5 * math.log(2 * math.pi)) - log_jac


def thesis_reward(mu, z, sigma, prior):
    """r = log(L+1) - log(1 + sum_i exp(clip(log q(z_i|x') - log q(z|x'), -50, 50)))."""
    u, log_jac = squash_terms(z)
    own = -((u - mu) ** 2).sum(-1) / (2 * sigma * sigma) - log_jac
    pu, pjac = squash_terms(prior)
    other = -((pu[None, :, :] - mu[:, None, :]) ** 2).sum(-1) / (2 * sigma * sigma) - pjac[None]
    ratio = (other - own[:, None]).clamp(-50.0, 50.0).exp().sum(-1)
    return math.log(prior.shape[0] + 1) - torch.log1p(ratio)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--hidden", type=int, default=128, help="both hidden layers, both nets")
    p.add_argument("--batch", type=int, default=128, help="SAC and discriminator batch")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--steps-per-epoch", type=int, default=1000)
    p.add_argument("--disc-steps", type=int, default=32)
    p.add_argument("--sac-steps", type=int, default=128)
    p.add_argument("--prior-samples", type=int, default=400)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)

    d, n_act, length, delta, box, sigma = 2, 2, 20, 0.1, 1.0, 0.1
    gamma, tau, lr, disc_lr = 1.0, 0.005, 3e-4, 1e-3
    a0, a_t, anneal = 3.0, 0.1, 4000
    hidden = [args.hidden, args.hidden]
    actor = Policy(d + d, n_act, hidden)
    q1, q2 = mlp([2 * d + n_act, *hidden, 1]), mlp([2 * d + n_act, *hidden, 1])
    q1_t, q2_t = mlp([2 * d + n_act, *hidden, 1]), mlp([2 * d + n_act, *hidden, 1])
    q1_t.load_state_dict(q1.state_dict())
    q2_t.load_state_dict(q2.state_dict())
    for t in (q1_t, q2_t):
        t.requires_grad_(False)
    disc = mlp([d, *hidden, d])
    actor_opt = torch.optim.Adam(actor.parameters(), lr=lr)
    critic_opt = torch.optim.Adam([*q1.parameters(), *q2.parameters()], lr=lr)
    disc_opt = torch.optim.Adam(disc.parameters(), lr=disc_lr)
    widths = {"x": d, "z": d, "a": n_act, "x2": d, "done": 1}
    replay, fifo = Fifo(1000, widths), Fifo(1000, widths)
    steps = 0

    pos = torch.zeros(d)
    s0 = pos.clone()
    z = torch.rand(d, generator=gen) * 2 - 1
    t_in_skill = 0
    rows = []
    for epoch in range(args.epochs):
        start = time.perf_counter()
        # 1. Collect.
        batch = {k: torch.zeros(args.steps_per_epoch, w) for k, w in widths.items()}
        with torch.no_grad():
            for i in range(args.steps_per_epoch):
                x = pos - s0
                a, _ = actor.sample(torch.cat([x, z])[None], torch.randn(1, n_act, generator=gen))
                a = a[0]
                pos = (pos + delta * a).clamp(-box, box)
                t_in_skill += 1
                done = t_in_skill == length
                batch["x"][i], batch["z"][i], batch["a"][i] = x, z, a
                batch["x2"][i], batch["done"][i] = pos - s0, float(done)
                if done:
                    pos = torch.zeros(d)
                    s0 = pos.clone()
                    z = torch.rand(d, generator=gen) * 2 - 1
                    t_in_skill = 0
        replay.push(batch)
        fifo.push(batch)
        t_collect = time.perf_counter() - start

        # 2. Discriminator: maximise log q(z|x').
        t0 = time.perf_counter()
        for _ in range(args.disc_steps):
            mb = fifo.sample(args.batch, gen)
            loss = -log_q(disc(mb["x2"]), mb["z"], sigma).mean()
            disc_opt.zero_grad(set_to_none=True)
            loss.backward()
            disc_opt.step()
        t_disc = time.perf_counter() - t0

        # 3. SAC on relabelled minibatches.
        t0 = time.perf_counter()
        t_reward = 0.0
        for _ in range(args.sac_steps):
            mb = replay.sample(args.batch, gen)
            tr = time.perf_counter()
            with torch.no_grad():
                prior = torch.rand(args.prior_samples, d, generator=gen) * 2 - 1
                reward = thesis_reward(disc(mb["x2"]), mb["z"], sigma, prior)
            t_reward += time.perf_counter() - tr
            alpha = a0 - min(steps / anneal, 1.0) * (a0 - a_t)
            inp, nxt = torch.cat([mb["x"], mb["z"]], 1), torch.cat([mb["x2"], mb["z"]], 1)
            done = mb["done"][:, 0]
            with torch.no_grad():
                na, nlogp = actor.sample(nxt, torch.randn(args.batch, n_act, generator=gen))
                nsa = torch.cat([nxt, na], 1)
                nq = torch.minimum(q1_t(nsa), q2_t(nsa))[:, 0]
                y = reward + gamma * (1 - done) * (nq - alpha * nlogp)
            sa = torch.cat([inp, mb["a"]], 1)
            critic_loss = ((q1(sa)[:, 0] - y) ** 2).mean() + ((q2(sa)[:, 0] - y) ** 2).mean()
            critic_opt.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic_opt.step()
            pa, logp = actor.sample(inp, torch.randn(args.batch, n_act, generator=gen))
            psa = torch.cat([inp, pa], 1)
            actor_loss = (alpha * logp - torch.minimum(q1(psa), q2(psa))[:, 0]).mean()
            actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            actor_opt.step()
            with torch.no_grad():
                for net, target in ((q1, q1_t), (q2, q2_t)):
                    for w, wt in zip(net.parameters(), target.parameters()):
                        wt.mul_(1 - tau).add_(w, alpha=tau)
            steps += 1
        t_sac = time.perf_counter() - t0 - t_reward
        rows.append(
            {
                "epoch": time.perf_counter() - start,
                "collect": t_collect,
                "discriminator": t_disc,
                "reward": t_reward,
                "sac": t_sac,
            }
        )

    timed = rows[1:] or rows
    med = {k: statistics.median(r[k] for r in timed) for k in rows[0]}
    print(
        json.dumps(
            {
                "benchmark": "torch_nav2d_epoch",
                "torch": torch.__version__,
                "threads": args.threads,
                "hidden": hidden,
                "batch": args.batch,
                "epochs": len(timed),
                **{f"median_{k}_s": v for k, v in med.items()},
            }
        )
    )


if __name__ == "__main__":
    main()
