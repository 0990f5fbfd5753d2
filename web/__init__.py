"""The pages people look at motion in: the data-set and run viewer (`animgan view`), the paper's
human rating study (`animgan study`), and what they share - the Flask application base served by
waitress on 127.0.0.1, the clip payload the 3D player draws, and the player itself
(static/player.js, on three.js from the npm registry: package.json, installed by `make venv`)."""
