"""LeRobot policy plugin ``airflow``: a small flow-matching action-chunk policy with real-time chunking (RTC)
and the AirVLA paper's payload-aware guidance inside the sampler.

LeRobot 0.6 (``lerobot.utils.import_utils.register_third_party_plugins``, called by ``lerobot-train``,
``lerobot-eval`` and the other scripts before they parse their arguments) imports every installed distribution
whose metadata Name starts with ``lerobot_policy_`` as a module of that name; importing this one registers
`AirflowConfig` under ``--policy.type=airflow``. LeRobot's factory then finds `AirflowPolicy` in
``modeling_airflow`` and ``make_airflow_pre_post_processors`` in ``processor_airflow`` by its naming convention.
Only the configuration (light: LeRobot's config classes) is imported here.
"""

from lerobot_policy_airflow.configuration_airflow import AirflowConfig, GuidanceConfig

__all__ = ["AirflowConfig", "GuidanceConfig"]
