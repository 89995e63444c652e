# Training-frame augmentation for every model (spn_torch/lane/augment.py): the originals plus
# `copies` transformed copies of each, mirrored with LEFT/RIGHT swapped half of the time,
# shifted by up to `shift` pixels (border replicated), brightness/contrast jittered.
copies: 4
mirror: true
shift: 3
shift_y: null
brightness: 0.1
contrast: 0.1
