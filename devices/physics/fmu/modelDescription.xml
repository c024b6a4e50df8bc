<?xml version="1.0" encoding="UTF-8"?>
<!-- Stepper -> syringe -> chamber pressure dynamics (thesis §4.3.1, §6.5.1); see
     devices/physics/chamber.py for the same model in Python. Generated once by hand-run script;
     value references match sources/syringe_chamber.c. -->
<fmiModelDescription
  fmiVersion="2.0"
  modelName="SyringeChamber"
  guid="{5b1e7f9a-3c2d-4e8f-9a61-c0ffee000641}"
  description="Three stepper-driven syringes inflating three soft-robot chambers"
  generationTool="continuum-hil"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="SyringeChamber"
    canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true">
    <SourceFiles>
      <File name="syringe_chamber.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="mm3"/>
    <Unit name="mm2"/>
    <Unit name="kPa"/>
    <Unit name="s"/>
    <Unit name="steps/s"/>
    <Unit name="steps"/>
    <Unit name="mm"/>
  </UnitDefinitions>
  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="volume_per_step_mm3" valueReference="0" causality="parameter" variability="fixed" description="syringe volume displaced per step">
      <Real start="0.39980897711269586" unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber_area_mm2" valueReference="1" causality="parameter" variability="fixed" description="chamber cross-section A">
      <Real start="7.0685834705770345" unit="mm2"/>
    </ScalarVariable>
    <ScalarVariable name="atmospheric_pressure_kpa" valueReference="2" causality="parameter" variability="fixed" description="ambient pressure">
      <Real start="101.325" unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="time_constant_s" valueReference="3" causality="parameter" variability="fixed" description="first-order lag of volume delivery">
      <Real start="0.15" unit="s"/>
    </ScalarVariable>
    <ScalarVariable name="chamber1_initial_air_volume_mm3" valueReference="4" causality="parameter" variability="fixed" description="air at rest V0">
      <Real start="1500.0" unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber2_initial_air_volume_mm3" valueReference="5" causality="parameter" variability="fixed" description="air at rest V0">
      <Real start="1450.0" unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber3_initial_air_volume_mm3" valueReference="6" causality="parameter" variability="fixed" description="air at rest V0">
      <Real start="1560.0" unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber1_saturation_pressure_kpa" valueReference="7" causality="parameter" variability="fixed" description="p_s of e = e_max tanh(p/p_s)">
      <Real start="30.0" unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="chamber2_saturation_pressure_kpa" valueReference="8" causality="parameter" variability="fixed" description="p_s of e = e_max tanh(p/p_s)">
      <Real start="27.0" unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="chamber3_saturation_pressure_kpa" valueReference="9" causality="parameter" variability="fixed" description="p_s of e = e_max tanh(p/p_s)">
      <Real start="33.0" unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="chamber1_max_elongation_mm" valueReference="10" causality="parameter" variability="fixed" description="saturation elongation e_max">
      <Real start="16.0" unit="mm"/>
    </ScalarVariable>
    <ScalarVariable name="chamber2_max_elongation_mm" valueReference="11" causality="parameter" variability="fixed" description="saturation elongation e_max">
      <Real start="14.5" unit="mm"/>
    </ScalarVariable>
    <ScalarVariable name="chamber3_max_elongation_mm" valueReference="12" causality="parameter" variability="fixed" description="saturation elongation e_max">
      <Real start="17.5" unit="mm"/>
    </ScalarVariable>
    <ScalarVariable name="stepper1_max_speed" valueReference="13" causality="parameter" variability="fixed" description="stepper slew rate">
      <Real start="1000.0" unit="steps/s"/>
    </ScalarVariable>
    <ScalarVariable name="stepper2_max_speed" valueReference="14" causality="parameter" variability="fixed" description="stepper slew rate">
      <Real start="1000.0" unit="steps/s"/>
    </ScalarVariable>
    <ScalarVariable name="stepper3_max_speed" valueReference="15" causality="parameter" variability="fixed" description="stepper slew rate">
      <Real start="1000.0" unit="steps/s"/>
    </ScalarVariable>
    <ScalarVariable name="stepper1_lower_steps" valueReference="16" causality="parameter" variability="fixed" description="lower stepper limit">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper2_lower_steps" valueReference="17" causality="parameter" variability="fixed" description="lower stepper limit">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper3_lower_steps" valueReference="18" causality="parameter" variability="fixed" description="lower stepper limit">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper1_upper_steps" valueReference="19" causality="parameter" variability="fixed" description="upper stepper limit">
      <Real start="1500.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper2_upper_steps" valueReference="20" causality="parameter" variability="fixed" description="upper stepper limit">
      <Real start="1500.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper3_upper_steps" valueReference="21" causality="parameter" variability="fixed" description="upper stepper limit">
      <Real start="1500.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper1_initial_steps" valueReference="22" causality="parameter" variability="fixed" description="stepper position at start">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper2_initial_steps" valueReference="23" causality="parameter" variability="fixed" description="stepper position at start">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper3_initial_steps" valueReference="24" causality="parameter" variability="fixed" description="stepper position at start">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper1_command" valueReference="30" causality="input" variability="continuous" description="commanded stepper position">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper2_command" valueReference="31" causality="input" variability="continuous" description="commanded stepper position">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper3_command" valueReference="32" causality="input" variability="continuous" description="commanded stepper position">
      <Real start="0.0" unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper1_steps" valueReference="40" causality="output" variability="continuous" initial="calculated" description="stepper position">
      <Real unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper2_steps" valueReference="41" causality="output" variability="continuous" initial="calculated" description="stepper position">
      <Real unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="stepper3_steps" valueReference="42" causality="output" variability="continuous" initial="calculated" description="stepper position">
      <Real unit="steps"/>
    </ScalarVariable>
    <ScalarVariable name="chamber1_volume_mm3" valueReference="43" causality="output" variability="continuous" initial="calculated" description="air volume delivered to the chamber">
      <Real unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber2_volume_mm3" valueReference="44" causality="output" variability="continuous" initial="calculated" description="air volume delivered to the chamber">
      <Real unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber3_volume_mm3" valueReference="45" causality="output" variability="continuous" initial="calculated" description="air volume delivered to the chamber">
      <Real unit="mm3"/>
    </ScalarVariable>
    <ScalarVariable name="chamber1_pressure_kpa" valueReference="46" causality="output" variability="continuous" initial="calculated" description="chamber gauge pressure">
      <Real unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="chamber2_pressure_kpa" valueReference="47" causality="output" variability="continuous" initial="calculated" description="chamber gauge pressure">
      <Real unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="chamber3_pressure_kpa" valueReference="48" causality="output" variability="continuous" initial="calculated" description="chamber gauge pressure">
      <Real unit="kPa"/>
    </ScalarVariable>
    <ScalarVariable name="chamber1_elongation_mm" valueReference="49" causality="output" variability="continuous" initial="calculated" description="chamber elongation">
      <Real unit="mm"/>
    </ScalarVariable>
    <ScalarVariable name="chamber2_elongation_mm" valueReference="50" causality="output" variability="continuous" initial="calculated" description="chamber elongation">
      <Real unit="mm"/>
    </ScalarVariable>
    <ScalarVariable name="chamber3_elongation_mm" valueReference="51" causality="output" variability="continuous" initial="calculated" description="chamber elongation">
      <Real unit="mm"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="29"/>
      <Unknown index="30"/>
      <Unknown index="31"/>
      <Unknown index="32"/>
      <Unknown index="33"/>
      <Unknown index="34"/>
      <Unknown index="35"/>
      <Unknown index="36"/>
      <Unknown index="37"/>
      <Unknown index="38"/>
      <Unknown index="39"/>
      <Unknown index="40"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="29"/>
      <Unknown index="30"/>
      <Unknown index="31"/>
      <Unknown index="32"/>
      <Unknown index="33"/>
      <Unknown index="34"/>
      <Unknown index="35"/>
      <Unknown index="36"/>
      <Unknown index="37"/>
      <Unknown index="38"/>
      <Unknown index="39"/>
      <Unknown index="40"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
