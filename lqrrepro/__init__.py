"""lqrrepro: reproduce Caarls (2020), Deep Reinforcement Learning with Embedded LQR Controllers."""

__version__ = "0.1.0"
