"""Control laws over fleet arrays: pure functions of inputs and explicit state.

Nothing in this package imports mujoco (a test enforces it).
"""
