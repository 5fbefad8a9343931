"""The layers and distributions every model here is built from: MLPs, the conv encoder and
decoder, symlog, two-hot, the categorical latents.

Introduced in: notebooks/02_rssm.ipynb
"""
