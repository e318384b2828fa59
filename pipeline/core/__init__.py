"""The mathematics: filters, IK, the biped, ZMP, stabilization, footsteps, inverse dynamics, re-timing, retargeting."""
