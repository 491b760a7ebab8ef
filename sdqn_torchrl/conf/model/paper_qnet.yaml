# The paper's Table I network.
name: paper_qnet
bias: true
init: kaiming
