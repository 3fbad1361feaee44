"""Tests of the simulated robot, session model, dumps and Spark-DSG import (clients)."""
