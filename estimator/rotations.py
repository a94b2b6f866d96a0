"""The rotation helpers the estimator's modules import: the base's (lighthouse/rotations.py,
vectorised, tested equal to scipy's Rotation), under the name estimator/ has always used.

Convention (docs/design.md): the paper's (alpha, beta, gamma) are extrinsic x-y-z angles,
R = Rz(gamma) Ry(beta) Rx(alpha); the estimator's rotation increment is a world-frame rotation
vector phi: R' = exp([phi]x) R.
"""
from lighthouse.rotations import (  # noqa: F401  (defined once, there; used across estimator/)
    align_vectors, euler_rate_matrix, euler_rate_matrix_inverse, euler_to_matrix, exp_so3,
    log_so3, matrix_to_euler, matrix_to_quat, octahedral_group, quat_to_matrix, skew,
    wrap_angle)
