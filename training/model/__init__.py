"""The networks and what runs them: the reference MotionCLR (`motionclr`), the diffusion schedule
(`diffusion`), the frozen text encoders (`text_encoders`, `clip_text`), the reference attention
edits (`official_edits`) and the safetensors file the engine loads (`io`)."""
