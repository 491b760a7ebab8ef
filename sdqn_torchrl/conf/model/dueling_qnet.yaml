name: dueling_qnet
bias: true
init: kaiming
