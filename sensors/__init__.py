"""roadbn's sensor models: from raw readings to likelihoods over network nodes.

``sensors`` knows no time ordering and no files; ``streams`` calls it.
"""
