"""yardscan planner: a yard outline becomes battery-feasible sweep sorties, flown over MAVSDK."""
