# No logger (fast tests).
{}
