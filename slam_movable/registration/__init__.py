"""Registration: ICP wrappers over small_gicp / Open3D and PCL's fitness score."""

from slam_movable.registration.fitness import Fitness, fitness_score, fitness_score_points
from slam_movable.registration.icp import RegistrationResult, Target, register, voxel_downsample

__all__ = ["Fitness", "RegistrationResult", "Target", "fitness_score", "fitness_score_points", "register",
           "voxel_downsample"]
