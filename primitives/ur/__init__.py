"""Universal Robots arms (CB3 and e-Series) through ur_rtde's RTDE interfaces."""
