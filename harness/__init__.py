"""The reference side: Pinocchio + numpy oracle, plant, trajectories, reference controllers, simulation."""
