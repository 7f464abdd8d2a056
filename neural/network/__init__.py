"""The network and its value forms: the sine MLP, the input encoding, V from the output, the
fused forward-and-gradient pass."""
