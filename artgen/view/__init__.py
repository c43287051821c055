"""`artgen view`: a sample (or an object folder) in 3D. `scene` turns a sample into
plain numpy glyphs, `server` shows them in the browser through viser, `picture`
draws them headless."""
