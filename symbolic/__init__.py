"""quadstep.symbolic: the paper's model, laws, Lyapunov functions and conditions in SymPy.

One module per equation group of the paper (Lee, Kim, ... "Backstepping Control of
Quadrotor-Type UAVs and Its Application to Teleoperation over the Internet"):

=====================  ===========================================================
module                 equations
=====================  ===========================================================
``model``              (1)-(2): S(.), vee, the UAV translational dynamics on SE(3)
``backstepping``       (3), (7)-(10): v, v_e, v_dot, v_bar and the decoding (9)
``tracking_lyapunov``  (4)-(6): V1, V2, P, Q, their derivatives, the guaranteed rate
``filter``             (12): the dynamic-extension filter and its exact step
``potential``          the obstacle potential phi_o, gradient, Hessian, Hessian rate
``virtual_point``      (11), (13), (14)
``teleop_lyapunov``    (15)-(17): V_p, Q_bar, u and Prop. 1
``haptics``            (18), (19) and Theorem 2.2's steady state
``pspm``               PSPM: E(k), D_min, Delta P_bar, the K-ellipsoid projection
``conditions``         every derived condition as a margin, beside its printed twin
=====================  ===========================================================
"""
