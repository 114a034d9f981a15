"""The wire: topic names and QoS, typed ``chpo_msgs`` <-> numpy conversions, and the per-step
messages as raw CDR bytes (the fast path).
"""
