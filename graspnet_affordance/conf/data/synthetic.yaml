# The embedded synthetic OUGD-like data set (generated on first use, cached by its config hash).
source: synthetic
root: null
