"""Retarget human motion (MDM / HumanML3D joints, BVH mocap, joint-position arrays) to the G1."""
