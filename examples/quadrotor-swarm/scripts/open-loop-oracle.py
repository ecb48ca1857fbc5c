#!/usr/bin/env python3
"""An independent check of `quadrotor-swarm optimal`: the same discrete open-loop problem
(forward Euler, nt = 160 over T = 4.5, the N = 6 preset's constants) written again in
PyTorch and minimised over the 160 x 24 controls by L-BFGS in float64 from u = 0.

    python3 open-loop-oracle.py STATES.csv INDEX [ROUNDS] [--trajectory]

STATES.csv is a file of `quadrotor-swarm sample` (z0..z71 columns); INDEX picks its row.
Each round is 300 L-BFGS iterations (strong Wolfe line search); the script prints the
cost after every round and the gradient norm at the end, and with --trajectory agent 0's
state and controls every 10 steps of the solution (the plan the README compares with the
controller's). Needs torch (not used by CI).
"""
import csv
import sys

import torch

torch.set_default_dtype(torch.float64)
N, T, NT = 6, 4.5, 160
H = T / NT
MASS, GRAVITY, BETA = 0.5, 1.0, 0.5
ALPHA_I, RADIUS, ALPHA_G = 0.1, 1.0, 1000.0


def dynamics(z, u):
    """This project's quadrotor (docs/problems.md) for every agent; no coupling."""
    zs, us = z.view(N, 12), u.view(N, 4)
    psi, theta, phi = zs[:, 3], zs[:, 4], zs[:, 5]
    f7 = torch.sin(psi) * torch.sin(phi) + torch.cos(psi) * torch.sin(theta) * torch.cos(phi)
    f8 = -torch.cos(psi) * torch.sin(phi) + torch.sin(psi) * torch.sin(theta) * torch.cos(phi)
    f9 = torch.cos(theta) * torch.cos(phi)
    a = us[:, 0] / MASS
    dv = torch.stack([a * f7, a * f8, a * f9 - GRAVITY], 1)
    return torch.cat([zs[:, 6:9], zs[:, 9:12], dv, us[:, 1:4]], 1).reshape(-1)


def running_cost(z, u):
    """exp(beta |u|^2 / N) + (alpha_I / (2N)) sum_{i<j} exp(-|p_i - p_j|^2 / (2 r^2))."""
    p = z.view(N, 12)[:, :3]
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    pairs = (torch.exp(-d2 / (2 * RADIUS**2)).sum() - N) / 2
    return torch.exp(BETA * (u * u).sum() / N) + ALPHA_I / (2 * N) * pairs


def cost(z0, target, controls):
    z, c = z0, 0.0
    for k in range(NT):
        c = c + H * running_cost(z, controls[k])
        z = z + H * dynamics(z, controls[k])
    return c + ALPHA_G * ((z - target) ** 2).sum() / (4 * N)


def main():
    trajectory = "--trajectory" in sys.argv
    args = [a for a in sys.argv[1:] if a != "--trajectory"]
    rows = list(csv.DictReader(open(args[0])))
    row = rows[int(args[1])]
    rounds = int(args[2]) if len(args) > 2 else 8
    z0 = torch.tensor([float(row[f"z{i}"]) for i in range(12 * N)])
    target = torch.zeros(12 * N)
    for i in range(N):
        target[12 * i : 12 * i + 3] = 2.0
    controls = torch.zeros(NT, 4 * N, requires_grad=True)
    opt = torch.optim.LBFGS(
        [controls], lr=1, max_iter=300, tolerance_grad=1e-9, tolerance_change=1e-14,
        history_size=50, line_search_fn="strong_wolfe",
    )

    def closure():
        opt.zero_grad()
        c = cost(z0, target, controls)
        c.backward()
        return c

    for r in range(rounds):
        opt.step(closure)
        print(f"round {r + 1}: cost {cost(z0, target, controls).item():.10f}", flush=True)
    c = closure()
    print(f"final cost {c.item():.10f}, gradient norm {controls.grad.norm().item():.3e}")
    if trajectory:
        print("step  x y z psi theta phi vx vy vz vpsi vtheta vphi | thrust tau_psi tau_theta tau_phi")
        with torch.no_grad():
            z = z0
            for k in range(NT):
                if k % 10 == 0:
                    state = " ".join(f"{v:6.2f}" for v in z[:12].tolist())
                    u = " ".join(f"{v:6.2f}" for v in controls[k, :4].tolist())
                    print(f"{k:4d} {state} | {u}")
                z = z + H * dynamics(z, controls[k])


if __name__ == "__main__":
    main()
