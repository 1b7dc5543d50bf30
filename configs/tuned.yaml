# The tuned preset: the paper's control law (41)-(50) on the paper's crane and task, with the
# three parameters below changed so that it reaches the paper's reported figures (Figs. 4-9:
# x5 at 0.593 rad in about 8 s, x1 at 0.06 m in about 20 s). Everything not listed is
# configs/paper.yaml. What each preset achieves, with the commands that printed it, is in
# docs/reproduction.md.
extends: paper.yaml
name: tuned

adaptive_fuzzy:
  K:
    - [20.51, 45.71]
    - [30.01, 1.16]
    # TUNED K3: printed [1.02, 60.42]. A_3 = [[0, 1], [-1.02, -60.42]] then has a pole at
    # -0.017 (time constant 59 s): the slew cannot settle within 25 s, whatever the adaptation
    # does. [6, 5] puts A_3's poles at -2 and -3.
    - [6.0, 5.0]
    - [45.01, 50.16]
  # TUNED P: the printed P violates (47) in blocks 2-4 (largest eigenvalues of its left side
  # 34.6, 5.26, 13.8 with the printed K), so the paper's Lyapunov argument does not cover it.
  # Here P solves (47) as an equality for the K above, so (47) holds in every block.
  P: solved
  # TUNED Q: printed 0.01 I_8. The solved P grows with Q; at 0.01 I_8 it is so small that
  # s = B^T P e, which drives the robust terms (44)-(46) and every adaptive law (48)-(50),
  # barely acts, and the slew takes 13.4 s to settle. Q = 20 I_8 brings that to 7.1 s (x1:
  # 18.9 s). Settling moves with Q in steps, not smoothly (x5: 12.2 s at Q = 10, 7.2 s at 15,
  # 6.9 s at 30; x1: 18.6 s at 30, 13.8 s at 35), and 20 sits inside a step. Until P was solved
  # exactly block diagonal (controller/riccati.py, solve_p) this was Q = 10, whose 7.3 s came
  # from rounding-level off-block entries of P, and was 12.2 s on a machine whose BLAS rounded
  # them otherwise.
  Q: 20.0
