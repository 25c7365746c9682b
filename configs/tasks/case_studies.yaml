# The paper's two case studies (GAFD 2.0, Section 5): a 40 mm ball and a rack gear, in the rack's
# first and second stable pose. Two tasks; the environment's cheapest task set.
kind: configs
name: case_studies
description: GAFD 2.0 case studies 1 and 2 (ball + rack gear, YuMi smart gripper)
configs:
  - ../case_studies/case_study_1.yaml
  - ../case_studies/case_study_2.yaml
