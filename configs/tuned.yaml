# The tuned preset: the paper's control law (41)-(50) on the paper's crane and task, with the
# parameters below changed so that it reaches the paper's reported figures (Figs. 4-9: x1 at
# 0.06 m in about 20 s, x5 at 0.593 rad in about 8 s). Everything not listed is configs/paper.yaml.
# What each preset achieves, with the commands that printed it: docs/reproduction.md.
extends: paper.yaml
name: tuned

adaptive_fuzzy:
  K:
    # TUNED K1: printed [20.51, 45.71]. A_1 = [[0, 1], [-20.51, -45.71]] has a pole at -0.45;
    # G_hat(0)'s 17 for g11 (the crane's is 0.9) scales the loop by about 0.05, and the trolley
    # then ends at the edge of its 2 % band. [6, 8] (poles -0.84, -7.2) settles it.
    - [6.0, 8.0]
    - [30.01, 1.16]
    # TUNED K3: printed [1.02, 60.42]. A_3 then has a pole at -1.02/60.42 = -0.017 (time constant
    # 59 s): the slew cannot settle within 25 s, whatever the adaptation does. [6, 5] puts the
    # poles at -2 and -3.
    - [6.0, 5.0]
    - [45.01, 50.16]
  # TUNED P: printed P violates (47) in blocks 2-4 (largest eigenvalues 34.6, 5.26, 13.8), so the
  # paper's Lyapunov argument does not cover it; here P solves (47) as an equality.
  P: solved
  # TUNED Q: printed 0.01 I_8. The solved P grows with Q; Q = I_8 makes s = B^T P e, which drives
  # the robust terms (44)-(46) and every adaptive law, large enough to remove the slew's
  # residual error (final x5 error about 10x smaller than with Q = 0.01 I_8).
  Q: 1.0
