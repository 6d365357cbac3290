"""Feature library of the ``classic`` domain: MountainCar physics as plain functions.

MountainCar-v0 moves the car by ``v += (a - 1) * 0.001 - 0.0025 * cos(3 x)`` and
``x += v``; the hill's height is ``sin(3 x)``. The helpers below turn that into
quantities a progress program can use. Each has type hints and a docstring,
which the prompt shows to the LLM.
"""

from __future__ import annotations

import math

GRAVITY = 0.0025
GOAL_POSITION = 0.5
MIN_POSITION = -1.2


def height(position: float) -> float:
    """Height of the hill at ``position`` (``sin(3 x)``, from -1 in the valley to 1).

    Args:
        position: Car position, from -1.2 to 0.6.
    """
    return math.sin(3.0 * position)


def mechanical_energy(position: float, velocity: float) -> float:
    """Kinetic plus potential energy of the car, in the env's units.

    The engine is too weak to climb straight up; the car reaches the goal by
    raising this energy through rocking, so it grows as the task progresses.

    Args:
        position: Car position, from -1.2 to 0.6.
        velocity: Car velocity, from -0.07 to 0.07.
    """
    return 0.5 * velocity * velocity + GRAVITY / 3.0 * math.sin(3.0 * position)


def energy_needed(position: float, velocity: float) -> float:
    """Energy still missing to coast up to the goal (0 once the car has enough).

    Args:
        position: Car position, from -1.2 to 0.6.
        velocity: Car velocity, from -0.07 to 0.07.
    """
    goal = GRAVITY / 3.0 * math.sin(3.0 * GOAL_POSITION)
    return max(0.0, goal - mechanical_energy(position, velocity))


def distance_to_goal(position: float) -> float:
    """Distance along the track from the car to the flag at 0.5.

    Args:
        position: Car position, from -1.2 to 0.6.
    """
    return max(0.0, GOAL_POSITION - position)
