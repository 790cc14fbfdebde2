"""Memory and foresight from the observation history: maps of the water and traffic forecasts.

:mod:`.current` maps the steady current from every flow grid of the episode, :mod:`.statics` the
static obstacles from every sonar return, :mod:`.tracks` associates the tracker's obstacles from
step to step and forecasts them (constant velocity, ORCA among themselves, a learned model).
"""
