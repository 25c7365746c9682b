# Finger and part materials, and static friction coefficients (dry) of finger/part pairs.
# Sources:
#  [ET-F] The Engineering ToolBox, "Friction and Friction Coefficients for various Materials"
#         (static, dry, clean surfaces): aluminium-steel 0.61, steel-steel 0.74, PTFE-steel 0.04,
#         aluminium-aluminium 1.05 (we cap metal-metal at 0.6: oxide films and oil in a cell).
#  [ET-D] The Engineering ToolBox, "Densities of Solids"; [ET-E] "Young's Modulus".
#  [MW]   MatWeb datasheets: PLA (1240 kg/m3, 3.5 GPa), PETG (1270 kg/m3, 2.1 GPa),
#         ABS (1050 kg/m3, 2.2 GPa), TPU 95A (1210 kg/m3, ~0.026 GPa).
#  [PL]   Polymer-on-metal and polymer-on-polymer values in the 0.3-0.5 range are typical of
#         published pin-on-disc tests of FDM parts (e.g. PLA on steel 0.3-0.4); TPU (rubber-like)
#         on metals and plastics 0.6-0.9 as for rubber on dry surfaces in [ET-F] (rubber 1.0, we
#         take lower values for a hard 95A grade).
#  [FDM]  Print rules of the printed finger materials (gafd/printcheck.py): a 0.4 mm nozzle; the
#         thinnest wall that prints solid is two perimeters, 2 x 0.4 = 0.8 mm (three, 1.2 mm, for
#         flexible TPU, which bridges and holds thin walls badly); overhangs up to 45 deg from the
#         vertical print without support (35 deg for TPU); tensile strength of a printed part
#         across its layers (the weak direction), about 60 % of the datasheet's in-plane figure
#         [MW]: PLA 60 -> 35 MPa, PETG 50 -> 30 MPa, ABS 40 -> 25 MPa, TPU 95A 40 -> 20 MPa.
materials:
  pla:        {density_kg_m3: 1240, youngs_modulus_GPa: 3.5,   kind: both,   printable: true,  source: "[MW]",
               nozzle_mm: 0.4, min_wall_mm: 0.8, max_overhang_deg: 45, tensile_strength_MPa: 35}
  petg:       {density_kg_m3: 1270, youngs_modulus_GPa: 2.1,   kind: both,   printable: true,  source: "[MW]",
               nozzle_mm: 0.4, min_wall_mm: 0.8, max_overhang_deg: 45, tensile_strength_MPa: 30}
  tpu_95a:    {density_kg_m3: 1210, youngs_modulus_GPa: 0.026, kind: finger, printable: true,  source: "[MW]",
               nozzle_mm: 0.4, min_wall_mm: 1.2, max_overhang_deg: 35, tensile_strength_MPa: 20}
  # a PLA finger printed with a TPU 95A contact skin on the fingertip (two-material FDM): the body's
  # stiffness and density are PLA's, the contact friction is TPU's (pairs below)
  pla_tpu_pad: {density_kg_m3: 1240, youngs_modulus_GPa: 3.5, kind: finger, printable: true, source: "[MW] PLA body; friction of TPU 95A",
                nozzle_mm: 0.4, min_wall_mm: 0.8, max_overhang_deg: 45, tensile_strength_MPa: 35}
  ptfe:       {density_kg_m3: 2200, youngs_modulus_GPa: 0.5,   kind: finger, printable: false, source: "[ET-D] [ET-E]"}
  aluminium:  {density_kg_m3: 2700, youngs_modulus_GPa: 69,    kind: both,   printable: false, source: "[ET-D] [ET-E]"}
  steel:      {density_kg_m3: 7850, youngs_modulus_GPa: 200,   kind: both,   printable: false, source: "[ET-D] [ET-E]"}
  abs:        {density_kg_m3: 1050, youngs_modulus_GPa: 2.2,   kind: part,   printable: true,  source: "[MW]",
               nozzle_mm: 0.4, min_wall_mm: 0.8, max_overhang_deg: 45, tensile_strength_MPa: 25}
  rubber:     {density_kg_m3: 1100, youngs_modulus_GPa: 0.05,  kind: part,   printable: false, source: "[ET-D]"}
  cardboard:  {density_kg_m3: 700,  youngs_modulus_GPa: 1.0,   kind: part,   printable: false, source: "[ET-D]"}
friction:
  # finger: pla  (hard finger contacts, 0.1 <= mu < 0.5)
  - {finger: pla, part: steel,      mu: 0.35, source: "[PL]"}
  - {finger: pla, part: aluminium,  mu: 0.35, source: "[PL]"}
  - {finger: pla, part: abs,        mu: 0.40, source: "[PL]"}
  - {finger: pla, part: pla,        mu: 0.40, source: "[PL]"}
  - {finger: pla, part: petg,       mu: 0.40, source: "[PL]"}
  - {finger: pla, part: rubber,     mu: 0.80, source: "[ET-F] rubber on dry surfaces"}
  - {finger: pla, part: cardboard,  mu: 0.45, source: "[ET-F] wood/paper on plastics ~0.4-0.5"}
  # finger: petg
  - {finger: petg, part: steel,     mu: 0.35, source: "[PL]"}
  - {finger: petg, part: aluminium, mu: 0.35, source: "[PL]"}
  - {finger: petg, part: abs,       mu: 0.40, source: "[PL]"}
  - {finger: petg, part: pla,       mu: 0.40, source: "[PL]"}
  # finger: tpu_95a (soft finger contacts, mu >= 0.5)
  - {finger: tpu_95a, part: steel,     mu: 0.60, source: "[PL] [ET-F]"}
  - {finger: tpu_95a, part: aluminium, mu: 0.60, source: "[PL] [ET-F]"}
  - {finger: tpu_95a, part: abs,       mu: 0.70, source: "[PL] [ET-F]"}
  - {finger: tpu_95a, part: pla,       mu: 0.70, source: "[PL] [ET-F]"}
  - {finger: tpu_95a, part: petg,      mu: 0.70, source: "[PL] [ET-F]"}
  - {finger: tpu_95a, part: cardboard, mu: 0.60, source: "[ET-F]"}
  - {finger: tpu_95a, part: rubber,    mu: 0.90, source: "[ET-F]"}
  # finger: pla_tpu_pad (the TPU skin touches the part: TPU's coefficients)
  - {finger: pla_tpu_pad, part: steel,     mu: 0.60, source: "as tpu_95a"}
  - {finger: pla_tpu_pad, part: aluminium, mu: 0.60, source: "as tpu_95a"}
  - {finger: pla_tpu_pad, part: abs,       mu: 0.70, source: "as tpu_95a"}
  - {finger: pla_tpu_pad, part: pla,       mu: 0.70, source: "as tpu_95a"}
  - {finger: pla_tpu_pad, part: petg,      mu: 0.70, source: "as tpu_95a"}
  - {finger: pla_tpu_pad, part: cardboard, mu: 0.60, source: "as tpu_95a"}
  - {finger: pla_tpu_pad, part: rubber,    mu: 0.90, source: "as tpu_95a"}
  # finger: aluminium (machined jaws)
  - {finger: aluminium, part: steel,     mu: 0.60, source: "[ET-F] 0.61"}
  - {finger: aluminium, part: aluminium, mu: 0.60, source: "[ET-F] capped"}
  - {finger: aluminium, part: abs,       mu: 0.35, source: "[PL]"}
  # finger: ptfe (frictionless point contacts, mu < 0.1: form closure)
  - {finger: ptfe, part: steel,     mu: 0.04, source: "[ET-F] PTFE on steel"}
  - {finger: ptfe, part: aluminium, mu: 0.05, source: "[ET-F]"}
  - {finger: ptfe, part: abs,       mu: 0.08, source: "[ET-F] PTFE on plastics"}
