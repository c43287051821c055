"""Real photos in: poses, masks and the object's frame, the model's inputs (`artgen capture`)."""
