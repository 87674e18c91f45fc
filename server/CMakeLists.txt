# Credentials (tokens file, hashes): used by the server and by `rigloc token new`.
add_library(rigloc_credentials credentials.cc)
add_library(rigloc::credentials ALIAS rigloc_credentials)
target_include_directories(rigloc_credentials PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_credentials PUBLIC rigloc::util OpenSSL::Crypto)

add_library(rigloc_service localization_service.cc session.cc session_registry.cc session_stream.cc
            session_snapshot.cc session_store.cc
            watchdog.cc map_store.cc metrics.cc metrics_http.cc)
add_library(rigloc::service ALIAS rigloc_service)
target_include_directories(rigloc_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_service PUBLIC rigloc::api_service rigloc::localizer rigloc::fusion rigloc::map
                      rigloc::credentials prometheus-cpp::core ${HIREDIS_LIBRARIES})

add_executable(rigloc-server main.cc)
target_link_libraries(rigloc-server PRIVATE rigloc::service gRPC::grpc++_reflection)

# The health probe of containers and orchestrators: gRPC and the health proto only.
add_executable(rigloc-health health_probe.cc)
target_link_libraries(rigloc-health PRIVATE rigloc::util rigloc::proto)
