"""CLI arguments of the smallest runs the command-line tests start (importable: conftest puts tests/ on sys.path)."""

#: a GAN small enough for a CLI run of a few steps (the MLP preset, shrunk)
TINY_TRAIN = ["--preset", "chairs-tiny-mlp", "--resolution", "16", "--batch-size", "2", "--eval-every", "0",
              "--set", "log_every=1", "--set", "field.width=16", "--set", "field.depth=2", "--set", "num_samples=6",
              "--set", "disc_channels=8", "--set", "disc_max_channels=16", "--set", "shape_dim=4",
              "--set", "appearance_dim=2", "--quiet"]
#: a field fit of a few rays
TINY_FIT = ["--preset", "fast", "--rays", "128", "--eval-views", "1", "--quiet"]
