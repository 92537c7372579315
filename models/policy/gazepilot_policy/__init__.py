"""The learned active-camera policy's recipe (so far: the reactive expert's baseline)."""
