"""Sinks beside the simulation loop: MCAP archive and Rerun recording writers."""
