"""Independent NumPy references for the ACER tests (plain Python loops)."""


def coefficient_loop(
    rewards, values, next_values, ratios, terminated, ended, K, gamma, alpha, b
):
    """z = Σ_{k=0}^{K} α^k d_k min(Π_{j≤k} ratio_j, b), stopping at an ended tuple.

    Written directly from eq. (8) of Wawrzyński & Tanwani (2013): the sum
    stops after the first tuple that ends the trajectory; a terminal next
    state has value 0.
    """
    z, prod = 0.0, 1.0
    for k in range(len(rewards)):
        if k > K:
            break
        prod *= float(ratios[k])
        next_value = 0.0 if terminated[k] else float(next_values[k])
        d = float(rewards[k]) + gamma * next_value - float(values[k])
        z += alpha**k * d * min(prod, b)
        if ended[k]:
            break
    return z
