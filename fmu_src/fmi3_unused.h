/*
 * The FMI 3.0 functions of the types, features and interfaces that this project's FMUs (the plant,
 * fmi3.c; the controller, controller/ctl_fmi3.c) do not have: they accept an empty request and
 * refuse anything else with Error and a message. Included once by each FMI 3 layer, which defines
 * before it:
 *
 *   FMI3_UNUSED_BEGIN(name, modes)          check the instance and the mode (return fmi3Error if not)
 *   FMI3_UNUSED_LOG(instance, format, ...)  log an error message
 *   FMI3_UNUSED_REFUSE(instance, function, why)  log "function: why." and give fmi3Error
 *   FMI3_UNUSED_MODES_GET, _SET, _ANY       the modes getters, setters and any call are allowed in
 */
#ifndef HELI_FMI3_UNUSED_H
#define HELI_FMI3_UNUSED_H

/* Types this FMU has no variables of: an empty request is fine, anything else an unknown reference. */
#define NO_VARIABLES_GET(function, type)                                                           \
    fmi3Status function(fmi3Instance instance, const fmi3ValueReference valueReferences[],         \
                        size_t nValueReferences, type values[], size_t nValues) {                  \
        (void)values;                                                                              \
        (void)nValues;                                                                             \
        FMI3_UNUSED_BEGIN(#function, FMI3_UNUSED_MODES_GET)                                                                \
        if (nValueReferences == 0) return fmi3OK;                                                  \
        FMI3_UNUSED_LOG(instance,                                  \
                  "%s: unknown value reference %u (this FMU has no variables of this type).",      \
                  #function, valueReferences ? (unsigned)valueReferences[0] : 0u);                  \
        return fmi3Error;                                                                          \
    }
#define NO_VARIABLES_SET(function, type)                                                           \
    fmi3Status function(fmi3Instance instance, const fmi3ValueReference valueReferences[],         \
                        size_t nValueReferences, const type values[], size_t nValues) {            \
        (void)values;                                                                              \
        (void)nValues;                                                                             \
        FMI3_UNUSED_BEGIN(#function, FMI3_UNUSED_MODES_SET)                                                                \
        if (nValueReferences == 0) return fmi3OK;                                                  \
        FMI3_UNUSED_LOG(instance,                                  \
                  "%s: unknown value reference %u (this FMU has no variables of this type).",      \
                  #function, valueReferences ? (unsigned)valueReferences[0] : 0u);                  \
        return fmi3Error;                                                                          \
    }

NO_VARIABLES_GET(fmi3GetFloat32, fmi3Float32)
NO_VARIABLES_GET(fmi3GetInt8, fmi3Int8)
NO_VARIABLES_GET(fmi3GetUInt8, fmi3UInt8)
NO_VARIABLES_GET(fmi3GetInt16, fmi3Int16)
NO_VARIABLES_GET(fmi3GetUInt16, fmi3UInt16)
NO_VARIABLES_GET(fmi3GetUInt32, fmi3UInt32)
NO_VARIABLES_GET(fmi3GetInt64, fmi3Int64)
NO_VARIABLES_GET(fmi3GetUInt64, fmi3UInt64)
NO_VARIABLES_GET(fmi3GetBoolean, fmi3Boolean)
NO_VARIABLES_GET(fmi3GetString, fmi3String)
NO_VARIABLES_SET(fmi3SetFloat32, fmi3Float32)
NO_VARIABLES_SET(fmi3SetInt8, fmi3Int8)
NO_VARIABLES_SET(fmi3SetUInt8, fmi3UInt8)
NO_VARIABLES_SET(fmi3SetInt16, fmi3Int16)
NO_VARIABLES_SET(fmi3SetUInt16, fmi3UInt16)
NO_VARIABLES_SET(fmi3SetUInt32, fmi3UInt32)
NO_VARIABLES_SET(fmi3SetInt64, fmi3Int64)
NO_VARIABLES_SET(fmi3SetUInt64, fmi3UInt64)
NO_VARIABLES_SET(fmi3SetBoolean, fmi3Boolean)
NO_VARIABLES_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    FMI3_UNUSED_BEGIN("fmi3GetBinary", FMI3_UNUSED_MODES_GET)
    return nValueReferences == 0 ? fmi3OK : FMI3_UNUSED_REFUSE(instance, "fmi3GetBinary", "this FMU has no Binary variables");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                         size_t nValues) {
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    FMI3_UNUSED_BEGIN("fmi3SetBinary", FMI3_UNUSED_MODES_SET)
    return nValueReferences == 0 ? fmi3OK : FMI3_UNUSED_REFUSE(instance, "fmi3SetBinary", "this FMU has no Binary variables");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
    (void)valueReferences;
    (void)values;
    FMI3_UNUSED_BEGIN("fmi3GetClock", FMI3_UNUSED_MODES_ANY)
    return nValueReferences == 0 ? fmi3OK : FMI3_UNUSED_REFUSE(instance, "fmi3GetClock", "this FMU has no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
    (void)valueReferences;
    (void)values;
    FMI3_UNUSED_BEGIN("fmi3SetClock", FMI3_UNUSED_MODES_ANY)
    return nValueReferences == 0 ? fmi3OK : FMI3_UNUSED_REFUSE(instance, "fmi3SetClock", "this FMU has no clocks");
}

/* ---- dependencies, FMU state, derivatives ------------------------------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetNumberOfVariableDependencies",
                       "not provided; the dependencies are in the model description's ModelStructure");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetVariableDependencies",
                       "not provided; the dependencies are in the model description's ModelStructure");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetDirectionalDerivative", "not provided (providesDirectionalDerivative = false)");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                    size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetAdjointDerivative", "not provided (providesAdjointDerivatives = false)");
}

/* ---- configuration mode and clocks: not offered ------------------------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return FMI3_UNUSED_REFUSE(instance, "fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return FMI3_UNUSED_REFUSE(instance, "fmi3ExitConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    (void)qualifiers;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return FMI3_UNUSED_REFUSE(instance, "fmi3GetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    return FMI3_UNUSED_REFUSE(instance, "fmi3SetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return FMI3_UNUSED_REFUSE(instance, "fmi3SetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    return FMI3_UNUSED_REFUSE(instance, "fmi3SetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return FMI3_UNUSED_REFUSE(instance, "fmi3SetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return FMI3_UNUSED_REFUSE(instance, "fmi3EvaluateDiscreteStates", "this FMU has no clocked partitions");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    return FMI3_UNUSED_REFUSE(instance, "fmi3ActivateModelPartition", "this FMU offers no Scheduled Execution");
}

#endif
