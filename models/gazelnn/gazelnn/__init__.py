"""GazeLNN: ImageNet-pretrained features + a CfC liquid cell that predicts 8-fixation scanpaths."""

RECIPE_VERSION = "2.0.0"
