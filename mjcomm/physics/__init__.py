"""The physics layer: the arm (MJCF in MuJoCo MJX), its step's linear algebra and the price of a
visible message. Imports nothing else of mjcomm."""
