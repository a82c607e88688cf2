# Rough ground: random plane waves, peak height 1-2 cm, 0.4-0.8 m wavelength, on a 5 cm grid.
kind: rough
amplitude_m: [0.01, 0.02]
wavelength_m: [0.4, 0.8]
start_x_m: 1.0
resolution_m: 0.05
length_m: 14.0
width_m: 2.0
waves: 8
