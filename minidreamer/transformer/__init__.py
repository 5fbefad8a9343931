"""Generation 3, a transformer dynamics core (Dreaming with Transformers), notebook 04: the
RSSM's GRU replaced by a causal transformer with a memory length (``core``); GTrXL's gated
residuals (``gates``) as an option beside plain residual sums.

Introduced in: notebooks/04_transformer.ipynb
"""
