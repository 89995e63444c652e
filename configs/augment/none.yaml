# No augmentation: the models train on the training frames as they are.
copies: 0
mirror: true
shift: 3
shift_y: null
brightness: 0.0
contrast: 0.0
