"""The scripts that fit our small shipped models (confidence, contacts, landmark regressor, the
detector error model, the world-joint error model) on synthetic training takes."""
