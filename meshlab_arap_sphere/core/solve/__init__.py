"""From a start to a certified map: the ARAP loop (paper Secs. 5-6), flip repair, the
polish and its objectives (rigidity, sampling), and the chain, ``parametrize``.
"""
