"""``--gym-packages sb3_integration.zoo_tune``: the Zoo's ``-optimize`` also tunes ADS's alpha and lambda.

Importing it registers the env ids of :mod:`sb3_integration.zoo` and wraps the Zoo's Optuna samplers
(:func:`sb3_integration.zoo.register_ads_tuning`).
"""

from sb3_integration.zoo import register_ads_tuning

register_ads_tuning()
