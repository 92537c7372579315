"""GazeLNN: MobileNetV3 features + a CfC liquid cell that predicts 8-fixation scanpaths."""

RECIPE_VERSION = "1.0.0"
