"""3D-aware GANs: generators ``G = R o F`` (the MLP of GRAF, tri-planes, Platonic GAN, HoloGAN, a 2D
baseline), discriminators, losses on logits, and :mod:`~anerf.models.gan.registry`, the one way from
``--model NAME`` to a generator and its discriminator."""
