"""The paper's data-collection protocol: poses, tap and shear, FT and camera streams, filtering,
pairing by timestamp, and the lab-layout writer."""
