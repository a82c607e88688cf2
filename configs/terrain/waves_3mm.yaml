# Gentle heightfield waves: 3 mm peak, 0.4-0.8 m wavelengths, 4 m wide so that a drifting walk
# stays on the field.
kind: rough
amplitude_m: 0.003
wavelength_m: [0.4, 0.8]
start_x_m: 1.0
resolution_m: 0.05
length_m: 14.0
width_m: 4.0
waves: 8
