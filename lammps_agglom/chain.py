"""docs/model.md section 7's experiment as a scene (inputs/chain_impact.in): pure numpy.

A striker (tags 1..M; M = 1, the section's sphere, by default) meets a straight chain of N
touching, bonded spheres (tags M+1..M+N) along its axis, both at V; the striker's axis is
offset sideways by b radii (b = 0: head-on). M > 1 or b > 0 make it an aggregate-aggregate
impact with rotation. The options (N, V, M, b) are lammps_agglom.options.RunOptions'.
"""
from __future__ import annotations

import math

import numpy as np

CHAIN_RADIUS = 7.255663357195624e-05  # m, the paper scene's radius


def chain_values(opts):
    """{scene.Scene field: value} of the chain scene: box side L (m) with room for both
    bodies, N_s = N + M, the volume fraction Q_v that gives radius CHAIN_RADIUS, and Q_o
    with V_o = V (m/s), V'_min = √(3ζHA_f/(2ρ)) (paper eq. 7 ff.)."""
    N, M, V = opts.N, opts.M, opts.V
    r = CHAIN_RADIUS
    L = 4.0 * (N + 3) * 2 * r
    v_min_wall = math.sqrt(3 * opts.zeta * opts.H * opts.Af / (2 * opts.rho))
    if M > 1:
        L = 4.0 * (N + M + 2) * 2 * r
    return dict(N_s=N + M, L=L, Q_v=4 / 3 * math.pi * r ** 3 * (N + M) / L ** 3,
                Q_o=V / v_min_wall)


def chain_scene(scene, M=1, b=0.0):
    """Positions, radii, velocities of the chain experiment (tag order), SI units: the
    striker's M spheres, its front one (tag M) 0.2 r short of touching the chain's first."""
    n = scene.N_s
    r = scene.derived["r"]
    V = scene.derived["V_o"]
    c = 0.5 * scene.L
    pos = np.full((n, 3), c)
    pos[M:, 0] = c + 2 * r * np.arange(n - M)
    pos[:M, 0] = c - 2 * r - 0.2 * r - 2 * r * np.arange(M - 1, -1, -1)
    pos[:M, 1] = c + b * r
    vel = np.zeros((n, 3))
    vel[:M, 0] = V
    vel[M:, 0] = -V
    return pos, np.full(n, r), vel
