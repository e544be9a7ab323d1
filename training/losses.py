"""Training losses: the masked x0 feature loss of the reference recipe (`masked_mse`), and
geometric losses on the joints recovered from predicted features (PyTorch, differentiable).

The 263-d features hold the root's velocity and each joint's position relative to the root as
separate numbers. A model that predicts both slightly inconsistently makes a foot that should
stand still slide over the floor once the two are combined into world positions, even though
each feature alone is close to the data. These losses look at the combined result:

- foot contact: world velocity of the feet (ankles and toes) on the frames the data marks as
  contacts should be zero, as in the foot-contact loss of Tevet et al.'s MDM;
- joint velocity: world velocities of all joints match the data's, which also damps the
  frame-to-frame jitter a per-feature loss leaves.

Distances are in centimetres so that the numbers are of the same order as the feature loss.
"""

from __future__ import annotations

import torch


def masked_mse_rows(pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """[B]: each row's mean squared error over its real frames (padding masked)."""
    mask = (torch.arange(pred.shape[1], device=pred.device)[None] < lengths.to(pred.device)[:, None]).float()
    per_frame = ((pred - target) ** 2).mean(-1)
    return (per_frame * mask).sum(1) / mask.sum(1)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the real frames of each row (padding masked), averaged over rows."""
    return masked_mse_rows(pred, target, lengths).mean()


# Feature layout (spec 4.1): yaw rate, root XZ velocity, root height, 21 root-relative joints,
# ... , then four foot contacts (left ankle, left toe, right ankle, right toe).
_RIC = slice(4, 67)
# Joints of the upper body (SMPL 22-joint order): spine1-3, neck, collars, head, shoulders, elbows,
# wrists. Their features: root-relative positions (ric, joint j at 4 + 3 (j-1)) and 6-d rotations
# (67 + 6 (j-1)); the root channels, velocities and foot contacts are not among them.
UPPER_BODY = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
UPPER_BODY_FEATURES = tuple(
    [4 + 3 * (j - 1) + k for j in UPPER_BODY for k in range(3)]
    + [67 + 6 * (j - 1) + k for j in UPPER_BODY for k in range(6)]
)
CONTACT_JOINTS = (7, 10, 8, 11)
_CONTACTS = slice(259, 263)


def _qrot_y(angle: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotates v [..., 3] by the inverse of the root's yaw quaternion (cos a, 0, sin a, 0).

    The features store the root's yaw as quaternion (cos a, 0, sin a, 0); recover_from_ric applies
    its inverse, which rotates by -2a about Y.
    """
    c, s = torch.cos(2.0 * angle), torch.sin(2.0 * angle)
    x, y, z = v.unbind(-1)
    return torch.stack([c * x - s * z, y, s * x + c * z], dim=-1)


def features_to_joints(f: torch.Tensor) -> torch.Tensor:
    """[B, T, 263] de-normalised features -> [B, T, 22, 3] world joints (HumanML3D recover_from_ric)."""
    yaw_rate = f[..., 0]
    angle = torch.cumsum(torch.nn.functional.pad(yaw_rate[..., :-1], (1, 0)), dim=-1)
    vel = torch.zeros(f.shape[:-1] + (3,), dtype=f.dtype, device=f.device)
    vel[..., 1:, 0] = f[..., :-1, 1]
    vel[..., 1:, 2] = f[..., :-1, 2]
    root = torch.cumsum(_qrot_y(angle, vel), dim=-2)
    root = torch.stack([root[..., 0], f[..., 3], root[..., 2]], dim=-1)
    ric = f[..., _RIC].reshape(f.shape[:-1] + (21, 3))
    ric = _qrot_y(angle[..., None], ric)
    ric = ric + torch.stack([root[..., 0], torch.zeros_like(root[..., 0]), root[..., 2]], dim=-1)[..., None, :]
    return torch.cat([root[..., None, :], ric], dim=-2)


def geometric_losses(pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor, mean, std) -> dict:
    """Foot-contact and joint-velocity losses of normalised predictions against normalised targets.

    pred, target: [B, T, 263] normalised features; lengths [B]; mean, std tensors [263]. Frames
    past a clip's length are padding and do not count. Returns {"foot": ..., "velocity": ...}.
    """
    p = features_to_joints(pred * std + mean) * 100.0
    g = features_to_joints(target * std + mean) * 100.0
    t = pred.shape[1]
    # A velocity from frame i to i+1 counts when both frames are inside the clip.
    valid = (torch.arange(t - 1, device=pred.device)[None] < (lengths.to(pred.device)[:, None] - 1)).float()
    vp, vg = p[:, 1:] - p[:, :-1], g[:, 1:] - g[:, :-1]
    per_frame = ((vp - vg) ** 2).sum(-1).mean(-1)  # [B, T-1]
    velocity = ((per_frame * valid).sum(1) / valid.sum(1).clamp(min=1)).mean()
    contact = (target * std + mean)[:, :-1, _CONTACTS].clamp(0.0, 1.0) * valid[..., None]  # [B, T-1, 4]
    foot_speed = (vp[:, :, list(CONTACT_JOINTS)] ** 2).sum(-1)  # [B, T-1, 4]
    foot = (foot_speed * contact).sum((1, 2)) / contact.sum((1, 2)).clamp(min=1)
    return {"foot": foot.mean(), "velocity": velocity}
