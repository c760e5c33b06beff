"""Path-following core: pure numpy, no ROS (the contract is doc/CONTRACTS.md)."""

from snake_path_follower.core import hard_paths, scenarios
from snake_path_follower.core.follower import Arrangement, PathFollower
from snake_path_follower.core.kinematics import (bending_angles, forward_kinematics,
                                                 inverse_kinematics, joint_rotation)
from snake_path_follower.core.model import SnakeModel
from snake_path_follower.core.path import PathError, TargetPath

__all__ = [
    'Arrangement', 'PathError', 'PathFollower', 'SnakeModel', 'TargetPath', 'bending_angles',
    'forward_kinematics', 'hard_paths', 'inverse_kinematics', 'joint_rotation', 'scenarios',
]
