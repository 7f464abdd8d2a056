"""Studies the stage runs on particular systems beyond scoring: the 9-D game's three-way
region and the narrow passage's safety-filter scenarios."""
