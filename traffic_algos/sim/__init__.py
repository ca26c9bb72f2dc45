"""The fast path: scenarios, the numba tick loop, fault injection and its memory bound."""
