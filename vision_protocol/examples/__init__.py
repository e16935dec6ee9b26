"""Example job file of the reference vision server, its images and their generator."""
