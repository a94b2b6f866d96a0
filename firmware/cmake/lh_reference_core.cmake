# lh_reference_core(NAME SOURCES src... [OPTIONS copt...]): the core built with
# LH_REFERENCE_PATH=1 (every pulse on the general path, src/lh_reorder.c), its symbols
# renamed lhref_* (lh_prefix_symbols.cmake), as an interface library NAME to link beside
# the default build.  The fast-path oracle (tests/host/lh_diff.h) compares the two.
set(LH_PREFIX_SCRIPT ${CMAKE_CURRENT_LIST_DIR}/lh_prefix_symbols.cmake)
function(lh_reference_core name)
  cmake_parse_arguments(R "" "" "SOURCES;OPTIONS" ${ARGN})
  add_library(${name}_build STATIC ${R_SOURCES})
  target_include_directories(${name}_build PUBLIC ${CMAKE_CURRENT_FUNCTION_LIST_DIR}/../include)
  target_compile_definitions(${name}_build PRIVATE LH_REFERENCE_PATH=1)
  target_compile_options(${name}_build PRIVATE ${R_OPTIONS})
  set(out ${CMAKE_CURRENT_BINARY_DIR}/lib${name}.a)
  add_custom_command(OUTPUT ${out}
    COMMAND ${CMAKE_COMMAND} -DNM=${CMAKE_NM} -DOBJCOPY=${CMAKE_OBJCOPY}
            -DIN=$<TARGET_FILE:${name}_build> -DOUT=${out} -DPREFIX=lhref_ -P ${LH_PREFIX_SCRIPT}
    DEPENDS ${name}_build ${LH_PREFIX_SCRIPT} VERBATIM)
  add_custom_target(${name}_prefixed DEPENDS ${out})
  add_library(${name} INTERFACE)
  target_link_libraries(${name} INTERFACE ${out})
  add_dependencies(${name} ${name}_prefixed)
endfunction()
