# No scheduler: a constant learning rate (the paper's Adam). An empty node, so nothing is instantiated.
