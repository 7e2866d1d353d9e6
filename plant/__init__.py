"""The plant layer, below synthesis and HIL alike: the robot file, the voltage-driven model
(Eqs. 14-39), the double-precision laws, the sensor model, scenarios and the one closed loop."""
